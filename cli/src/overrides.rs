//! `--set key=value` overrides on a TOML document, applied before it is deserialised so that
//! the config structs' `deny_unknown_fields` names any misspelt key.

use anyhow::{Context, Result, bail};
use toml::Value;

/// Parses `a.b.c=value`; the value is read as TOML (numbers, booleans, arrays, quoted
/// strings) and falls back to a bare string, so `--set env.stage=1-2` works unquoted.
pub fn parse(s: &str) -> Result<(Vec<String>, Value)> {
    let (key, raw) = s
        .split_once('=')
        .with_context(|| format!("--set '{s}' must look like section.key=value"))?;
    let path: Vec<String> = key.trim().split('.').map(|p| p.trim().to_owned()).collect();
    if path.iter().any(|p| p.is_empty()) {
        bail!("--set '{s}': empty key segment in '{key}'");
    }
    let raw = raw.trim();
    let value = toml::from_str::<toml::Table>(&format!("v = {raw}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| Value::String(raw.to_owned()));
    Ok((path, value))
}

/// Sets `path` in `doc`, creating tables on the way.
pub fn apply(doc: &mut toml::Table, path: &[String], value: Value) -> Result<()> {
    let (last, parents) = path.split_last().context("empty --set key")?;
    let mut cur = doc;
    for (i, p) in parents.iter().enumerate() {
        let entry = cur
            .entry(p.clone())
            .or_insert_with(|| Value::Table(toml::Table::new()));
        cur = match entry {
            Value::Table(t) => t,
            _ => bail!(
                "--set {}: '{}' is a value, not a section",
                path.join("."),
                parents[..=i].join(".")
            ),
        };
    }
    cur.insert(last.clone(), value);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ConfigArgs;
    use crate::config::tests::preset;

    #[test]
    fn typed_values_and_bare_strings() {
        let (p, v) = parse("learner.lr=0.001").unwrap();
        assert_eq!(p, ["learner", "lr"]);
        assert_eq!(v.as_float(), Some(0.001));
        assert_eq!(parse("a.b=true").unwrap().1.as_bool(), Some(true));
        assert_eq!(parse("env.stage=1-2").unwrap().1.as_str(), Some("1-2"));
        assert_eq!(parse("a=[1, 2]").unwrap().1.as_array().unwrap().len(), 2);
        assert!(parse("novalue").is_err());
        assert!(parse("a..b=1").is_err());
    }

    #[test]
    fn apply_creates_sections_and_refuses_to_descend_into_values() {
        let mut doc: toml::Table = toml::from_str("[env]\nstage = \"1-1\"\n").unwrap();
        apply(
            &mut doc,
            &["env".into(), "stage".into()],
            Value::String("2-1".into()),
        )
        .unwrap();
        apply(
            &mut doc,
            &["learner".into(), "lr".into()],
            Value::Float(0.1),
        )
        .unwrap();
        assert_eq!(doc["env"]["stage"].as_str(), Some("2-1"));
        assert_eq!(doc["learner"]["lr"].as_float(), Some(0.1));
        let err = apply(
            &mut doc,
            &["env".into(), "stage".into(), "x".into()],
            Value::Integer(1),
        )
        .unwrap_err();
        assert!(err.to_string().contains("'env.stage' is a value"), "{err}");
    }

    // Overrides against run.seed: the seeds' one authority (config.rs's DERIVED).
    #[test]
    fn a_component_seed_beside_run_seed_is_refused_and_alone_is_kept() {
        for set in [
            ["run.seed=7", "eval.seed=11"],
            ["run.seed=7", "env.seed=11"],
        ] {
            let e = format!("{:#}", preset("smoke", &set).unwrap_err());
            assert!(
                e.contains(&set[1][..set[1].len() - 3]) && e.contains("run.seed"),
                "{e}"
            );
        }
        // A resolved file holds the derived seeds: it loads, and a new run.seed re-derives.
        let a = preset("smoke", &["run.seed=7"]).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("config.toml");
        std::fs::write(&file, a.to_toml().unwrap()).unwrap();
        let load = |set: &str| {
            let set = vec![set.to_owned()];
            let config = Some(file.clone());
            crate::config::RunConfig::load(
                &ConfigArgs {
                    config,
                    set,
                    ..Default::default()
                },
                None,
            )
            .unwrap()
        };
        assert_eq!(load("run.seed=7").eval.seed, a.eval.seed);
        let b = preset("smoke", &["run.seed=8"]).unwrap();
        assert_eq!(load("run.seed=8").eval.seed, b.eval.seed);
        // Without run.seed a component's seed is its own.
        assert_eq!(preset("smoke", &["eval.seed=11"]).unwrap().eval.seed, 11);
    }
}
