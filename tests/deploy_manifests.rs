//! Static checks of the deployment files: deploy/k8s/*.yaml and deploy/docker-compose.yml.
//! No cluster is needed: the manifests are parsed and checked for what matters to a working
//! deployment (the workloads and their kinds, a volume for replay checkpoints, a GPU for the
//! learner, Services that the addresses in the arguments resolve to, volumes that exist), and
//! every command line is checked against the real binary's `--help`, so a renamed flag breaks
//! this test rather than a user's cluster.

use serde::Deserialize;
use serde_yaml::Value;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn k8s_docs() -> Vec<(String, Value)> {
    let dir = repo().join("deploy/k8s");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .expect("deploy/k8s exists")
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "yaml"))
        .collect();
    files.sort();
    let mut out = Vec::new();
    for f in files {
        let text = std::fs::read_to_string(&f).unwrap();
        for doc in serde_yaml::Deserializer::from_str(&text) {
            let v = Value::deserialize(doc)
                .unwrap_or_else(|e| panic!("{} is not valid YAML: {e}", f.display()));
            if !v.is_null() {
                out.push((f.file_name().unwrap().to_string_lossy().into_owned(), v));
            }
        }
    }
    out
}

fn s<'a>(v: &'a Value, path: &[&str]) -> Option<&'a Value> {
    let mut v = v;
    for p in path {
        v = v.get(*p)?;
    }
    Some(v)
}

fn str_at<'a>(v: &'a Value, path: &[&str]) -> &'a str {
    s(v, path)
        .and_then(Value::as_str)
        .unwrap_or_else(|| panic!("missing string at {path:?} in {v:?}"))
}

/// The long flags `warpzone <sub> --help` documents.
fn flags_of(sub: &str) -> BTreeSet<String> {
    let o = Command::new(env!("CARGO_BIN_EXE_warpzone"))
        .args([sub, "--help"])
        .output()
        .unwrap();
    assert!(o.status.success(), "warpzone {sub} --help failed: {o:?}");
    String::from_utf8_lossy(&o.stdout)
        .split(|c: char| c.is_whitespace() || c == ',' || c == '[' || c == ']')
        .filter(|w| w.starts_with("--"))
        .map(|w| {
            w.split('=')
                .next()
                .unwrap()
                .trim_end_matches("...")
                .to_owned()
        })
        .collect()
}

/// Every `--flag` of a command line must be one the subcommand knows.
fn check_command(where_: &str, args: &[String]) {
    let sub = args
        .first()
        .unwrap_or_else(|| panic!("{where_}: no subcommand"));
    let known = flags_of(sub);
    for a in &args[1..] {
        if let Some(flag) = a.strip_prefix("--") {
            let flag = format!("--{}", flag.split('=').next().unwrap());
            assert!(
                known.contains(&flag),
                "{where_}: `warpzone {sub}` has no {flag} (known: {known:?})"
            );
        }
    }
}

/// `https://name:port` addresses in the arguments; a plaintext `http://` one fails the test
/// (services send their token, which must never travel in clear between hosts).
fn addresses(args: &[String]) -> Vec<(String, u64)> {
    for a in args {
        assert!(
            !a.contains("http://"),
            "plaintext address in {a:?}: use https://"
        );
    }
    args.iter()
        .filter_map(|a| a.split_once("https://").map(|(_, rest)| rest))
        .filter_map(|hp| {
            let (h, p) = hp.split_once(':')?;
            Some((h.to_owned(), p.parse().ok()?))
        })
        .collect()
}

fn strings(v: Option<&Value>) -> Vec<String> {
    v.and_then(Value::as_sequence)
        .map(|s| {
            s.iter()
                .map(|x| x.as_str().expect("string").to_owned())
                .collect()
        })
        .unwrap_or_default()
}

/// Every pod mounts the warpzone-secrets Secret (not optional) and points the token file and
/// CA at it; servers also serve its certificate, and are probed through TLS (`warpzone
/// health`), since kubelet's own gRPC probes speak plaintext only.
fn check_k8s_security(where_: &str, pod: &Value, c: &Value, args: &[String]) {
    let env: BTreeMap<String, String> = s(c, &["env"])
        .and_then(Value::as_sequence)
        .into_iter()
        .flatten()
        .filter_map(|e| {
            Some((
                str_at(e, &["name"]).to_owned(),
                s(e, &["value"])?.as_str()?.to_owned(),
            ))
        })
        .collect();
    assert!(
        !env.contains_key("WARPZONE_TOKEN") && !env.contains_key("WARPZONE_INSECURE"),
        "{where_}: the token comes from the secret file, and nothing runs insecure"
    );
    let mut want = vec!["WARPZONE_TOKEN_FILE", "WARPZONE_TLS_CA"];
    let server = matches!(args[0].as_str(), "replay-server" | "learner");
    if server {
        want.extend(["WARPZONE_TLS_CERT", "WARPZONE_TLS_KEY"]);
    }
    let mount = s(c, &["volumeMounts"])
        .and_then(Value::as_sequence)
        .into_iter()
        .flatten()
        .find(|m| str_at(m, &["mountPath"]) == "/secrets")
        .unwrap_or_else(|| panic!("{where_}: nothing mounted at /secrets"));
    let volume = s(pod, &["volumes"])
        .and_then(Value::as_sequence)
        .into_iter()
        .flatten()
        .find(|v| str_at(v, &["name"]) == str_at(mount, &["name"]))
        .unwrap_or_else(|| panic!("{where_}: /secrets is no pod volume"));
    assert_eq!(
        str_at(volume, &["secret", "secretName"]),
        "warpzone-secrets",
        "{where_}: /secrets is not the warpzone-secrets Secret"
    );
    assert!(
        s(volume, &["secret", "optional"]).and_then(Value::as_bool) != Some(true),
        "{where_}: the secret must not be optional (pods would serve without auth)"
    );
    for k in want {
        let v = env.get(k).unwrap_or_else(|| panic!("{where_}: no {k}"));
        assert!(
            v.starts_with("/secrets/"),
            "{where_}: {k}={v} is not in the secret"
        );
    }
    // Evaluation reports choose the best checkpoint: only the learner and the evaluator
    // hold the evaluators' token, from a Secret of its own.
    let reports = matches!(args[0].as_str(), "learner" | "eval");
    assert_eq!(
        env.contains_key("WARPZONE_EVAL_TOKEN_FILE"),
        reports,
        "{where_}: WARPZONE_EVAL_TOKEN_FILE"
    );
    if let Some(f) = env.get("WARPZONE_EVAL_TOKEN_FILE") {
        let dir = f.rsplit_once('/').map_or("", |(d, _)| d);
        let m = s(c, &["volumeMounts"])
            .and_then(Value::as_sequence)
            .into_iter()
            .flatten()
            .find(|m| str_at(m, &["mountPath"]) == dir)
            .unwrap_or_else(|| panic!("{where_}: nothing mounted at {dir}"));
        let v = s(pod, &["volumes"])
            .and_then(Value::as_sequence)
            .into_iter()
            .flatten()
            .find(|v| str_at(v, &["name"]) == str_at(m, &["name"]))
            .unwrap_or_else(|| panic!("{where_}: {dir} is no pod volume"));
        assert_eq!(str_at(v, &["secret", "secretName"]), "warpzone-eval-token");
    }
    if server {
        for probe in ["readinessProbe", "livenessProbe"] {
            if let Some(p) = s(c, &[probe]) {
                assert!(
                    s(p, &["grpc"]).is_none(),
                    "{where_}: {probe} is a plaintext gRPC probe"
                );
                let cmd = strings(s(p, &["exec", "command"]));
                assert_eq!(
                    cmd.get(1).map(String::as_str),
                    Some("health"),
                    "{where_}: {probe}"
                );
            }
        }
    }
}

#[test]
fn kubernetes_manifests_hold_together() {
    let docs = k8s_docs();
    let mut objects: BTreeMap<(String, String), Value> = BTreeMap::new();
    let mut kustomization = None;
    for (file, d) in &docs {
        let kind = str_at(d, &["kind"]).to_owned();
        assert!(s(d, &["apiVersion"]).is_some(), "{file}: no apiVersion");
        if kind == "Kustomization" {
            kustomization = Some(d.clone());
            continue;
        }
        let name = str_at(d, &["metadata", "name"]).to_owned();
        assert!(
            objects
                .insert((kind.clone(), name.clone()), d.clone())
                .is_none(),
            "{file}: {kind}/{name} defined twice"
        );
    }

    // The kustomization lists exactly the files there are.
    let k = kustomization.expect("deploy/k8s/kustomization.yaml");
    let listed: BTreeSet<String> = strings(s(&k, &["resources"])).into_iter().collect();
    let present: BTreeSet<String> = docs
        .iter()
        .map(|(f, _)| f.clone())
        .filter(|f| f != "kustomization.yaml")
        .collect();
    assert_eq!(
        listed, present,
        "kustomization resources vs files in deploy/k8s"
    );

    let get = |kind: &str, name: &str| {
        objects
            .get(&(kind.to_owned(), name.to_owned()))
            .unwrap_or_else(|| panic!("no {kind}/{name} in deploy/k8s"))
    };
    let replay = get("StatefulSet", "replay-server");
    let learner = get("Deployment", "learner");
    let actor = get("Deployment", "actor");
    get("Deployment", "evaluator");

    // Replay checkpoints live on a claim from the StatefulSet's template.
    let claims: Vec<&str> = s(replay, &["spec", "volumeClaimTemplates"])
        .and_then(Value::as_sequence)
        .expect("replay-server has volumeClaimTemplates")
        .iter()
        .map(|c| str_at(c, &["metadata", "name"]))
        .collect();
    assert!(!claims.is_empty());
    let rc = &s(replay, &["spec", "template", "spec", "containers"]).unwrap()[0];
    let ckpt = strings(s(rc, &["args"]))
        .into_iter()
        .find_map(|a| a.strip_prefix("--checkpoint-dir=").map(str::to_owned))
        .expect("replay-server runs with --checkpoint-dir");
    let on_claim = s(rc, &["volumeMounts"])
        .and_then(Value::as_sequence)
        .unwrap()
        .iter()
        .any(|m| {
            claims.contains(&str_at(m, &["name"])) && ckpt.starts_with(str_at(m, &["mountPath"]))
        });
    assert!(
        on_claim,
        "the checkpoint dir {ckpt} is not on the claim volume"
    );

    // The learner asks for a GPU; actors scale by replicas.
    let lc = &s(learner, &["spec", "template", "spec", "containers"]).unwrap()[0];
    assert!(
        s(lc, &["resources", "limits", "nvidia.com/gpu"]).is_some(),
        "the learner requests no nvidia.com/gpu"
    );
    assert!(
        s(actor, &["spec", "replicas"])
            .and_then(Value::as_u64)
            .unwrap_or(0)
            >= 1
    );

    // Services: name -> (selector, ports).
    let services: BTreeMap<String, (Value, BTreeSet<u64>)> = objects
        .iter()
        .filter(|((k, _), _)| k == "Service")
        .map(|((_, n), v)| {
            let ports = s(v, &["spec", "ports"])
                .and_then(Value::as_sequence)
                .unwrap()
                .iter()
                .map(|p| s(p, &["port"]).and_then(Value::as_u64).unwrap())
                .collect();
            (
                n.clone(),
                (s(v, &["spec", "selector"]).unwrap().clone(), ports),
            )
        })
        .collect();
    let pvcs: BTreeSet<&str> = objects
        .keys()
        .filter(|(k, _)| k == "PersistentVolumeClaim")
        .map(|(_, n)| n.as_str())
        .collect();

    for ((kind, name), obj) in &objects {
        if kind != "Deployment" && kind != "StatefulSet" {
            continue;
        }
        let labels = s(obj, &["spec", "template", "metadata", "labels"]).unwrap();
        assert_eq!(
            s(obj, &["spec", "selector", "matchLabels"]).unwrap(),
            labels,
            "{kind}/{name}: selector and pod labels differ"
        );
        let pod = s(obj, &["spec", "template", "spec"]).unwrap();
        let mut volumes: BTreeSet<String> = BTreeSet::new();
        for v in s(pod, &["volumes"])
            .and_then(Value::as_sequence)
            .into_iter()
            .flatten()
        {
            volumes.insert(str_at(v, &["name"]).to_owned());
            if let Some(c) = s(v, &["persistentVolumeClaim", "claimName"]) {
                assert!(
                    pvcs.contains(c.as_str().unwrap()),
                    "{kind}/{name}: claim {c:?} is not defined"
                );
            }
        }
        for c in s(obj, &["spec", "volumeClaimTemplates"])
            .and_then(Value::as_sequence)
            .into_iter()
            .flatten()
        {
            volumes.insert(str_at(c, &["metadata", "name"]).to_owned());
        }
        for c in s(pod, &["containers"])
            .and_then(Value::as_sequence)
            .unwrap()
        {
            assert_eq!(str_at(c, &["image"]), "warpzone", "{kind}/{name}: image");
            let args = strings(s(c, &["args"]));
            check_command(&format!("{kind}/{name}"), &args);
            check_k8s_security(&format!("{kind}/{name}"), pod, c, &args);
            for m in s(c, &["volumeMounts"])
                .and_then(Value::as_sequence)
                .into_iter()
                .flatten()
            {
                let v = str_at(m, &["name"]);
                assert!(
                    volumes.contains(v),
                    "{kind}/{name}: mounts unknown volume {v}"
                );
            }
            // Services the addresses name must exist, expose the port and select pods.
            for (host, port) in addresses(&args) {
                let (sel, ports) = services
                    .get(&host)
                    .unwrap_or_else(|| panic!("{kind}/{name}: no Service {host}"));
                assert!(
                    ports.contains(&port),
                    "{kind}/{name}: Service {host} has no port {port}"
                );
                let selected = objects.values().any(|o| {
                    s(o, &["spec", "template", "metadata", "labels"]).is_some_and(|l| {
                        sel.as_mapping()
                            .unwrap()
                            .iter()
                            .all(|(k, v)| l.get(k) == Some(v))
                    })
                });
                assert!(selected, "Service {host} selects no pod");
            }
            // Envs and evaluators play the game: the ROM must be mounted where the image
            // looks for it.
            if matches!(args[0].as_str(), "actor" | "eval") {
                let mounts: Vec<&str> = s(c, &["volumeMounts"])
                    .and_then(Value::as_sequence)
                    .into_iter()
                    .flatten()
                    .map(|m| str_at(m, &["mountPath"]))
                    .collect();
                assert!(
                    mounts.contains(&"/assets"),
                    "{kind}/{name}: no ROM at /assets"
                );
            }
        }
    }
}

#[test]
fn compose_commands_are_ones_the_binary_knows() {
    let load = |f: &str| -> Value {
        let text = std::fs::read_to_string(repo().join("deploy").join(f)).unwrap();
        serde_yaml::from_str(&text).unwrap_or_else(|e| panic!("{f} is not YAML: {e}"))
    };
    let main = load("docker-compose.yml");
    let main_services = s(&main, &["services"]).and_then(Value::as_mapping).unwrap();
    for want in ["replay-server", "learner", "actor", "evaluator"] {
        assert!(
            main_services.contains_key(want),
            "compose has no {want} service"
        );
    }
    let gpu = load("docker-compose.gpu.yml");
    let gpu_services = s(&gpu, &["services"]).and_then(Value::as_mapping).unwrap();
    for name in gpu_services.keys() {
        assert!(
            main_services.contains_key(name),
            "docker-compose.gpu.yml overrides {name:?}, which docker-compose.yml lacks"
        );
    }
    let learner_gpu = s(
        &gpu,
        &[
            "services",
            "learner",
            "deploy",
            "resources",
            "reservations",
            "devices",
        ],
    );
    assert!(
        learner_gpu.is_some(),
        "the GPU override reserves no device for the learner"
    );

    for (file, services) in [
        ("docker-compose.yml", main_services),
        ("docker-compose.gpu.yml", gpu_services),
    ] {
        for (name, svc) in services {
            let name = name.as_str().unwrap();
            let args = strings(s(svc, &["command"]));
            if name == "tensorboard" || args.is_empty() {
                continue;
            }
            // ${VAR:-default} in values is fine: only flag names are checked.
            check_command(&format!("{file} service {name}"), &args);
            if file == "docker-compose.yml" && name != "certs" {
                check_compose_security(&main, name, svc);
            }
            // Actors must not be pinned to a name or index: `--scale` replicas share them.
            if name == "actor" {
                assert!(
                    args.iter().any(|a| a == "--index=auto"),
                    "actor without --index=auto"
                );
                assert!(
                    s(svc, &["container_name"]).is_none(),
                    "a scalable actor has a container_name"
                );
            }
            for (host, _) in addresses(&args) {
                assert!(
                    main_services.contains_key(host.as_str()),
                    "{file} {name}: no service {host}"
                );
            }
        }
    }
}

/// A compose service reads the token file and TLS material from the volume `certs` fills,
/// with the anchor's environment (merged in by `<<`) unless it sets its own.
fn check_compose_security(main: &Value, name: &str, svc: &Value) {
    let anchor = s(main, &["x-warpzone"]).expect("compose has the x-warpzone anchor");
    let env = s(svc, &["environment"])
        .or(s(anchor, &["environment"]))
        .unwrap();
    // A key of the mapping itself, or of the one it merges in (`<<: *env`).
    let var = |k: &str| {
        s(env, &[k])
            .or_else(|| s(env, &["<<", k]))
            .and_then(Value::as_str)
    };
    for k in [
        "WARPZONE_TOKEN_FILE",
        "WARPZONE_TLS_CA",
        "WARPZONE_TLS_CERT",
        "WARPZONE_TLS_KEY",
    ] {
        let v = var(k).unwrap_or_else(|| panic!("compose {name}: no {k}"));
        assert!(v.starts_with("/secrets/"), "compose {name}: {k}={v}");
    }
    assert!(var("WARPZONE_TOKEN").is_none() && var("WARPZONE_INSECURE").is_none());
    // Only the learner and the evaluator exchange evaluation reports.
    let eval = var("WARPZONE_EVAL_TOKEN_FILE");
    assert_eq!(
        eval.is_some(),
        matches!(name, "learner" | "evaluator"),
        "compose {name}: WARPZONE_EVAL_TOKEN_FILE = {eval:?}"
    );
    let vols = strings(s(svc, &["volumes"]).or(s(anchor, &["volumes"])));
    assert!(
        vols.iter().any(|v| v.starts_with("secrets:/secrets")),
        "compose {name}: does not mount the secrets volume: {vols:?}"
    );
    let certs = strings(s(main, &["services", "certs", "command"]));
    assert!(
        certs.first().is_some_and(|c| c == "certs"),
        "the certs service runs `warpzone certs`"
    );
}

/// A JSON-pointer step into a mapping key or a sequence index.
fn step_mut<'a>(v: &'a mut Value, key: &str) -> &'a mut Value {
    match v {
        Value::Sequence(seq) => &mut seq[key.parse::<usize>().expect("an index")],
        Value::Mapping(m) => m
            .get_mut(key)
            .unwrap_or_else(|| panic!("no key {key} in the target")),
        other => panic!("cannot step into {other:?} with {key}"),
    }
}

/// Applies one JSON 6902 operation (test, replace, remove: what the overlays use).
fn apply_op(doc: &mut Value, op: &Value, where_: &str) {
    let path = str_at(op, &["path"]);
    let keys: Vec<&str> = path.trim_start_matches('/').split('/').collect();
    let (last, parents) = keys.split_last().unwrap();
    let mut v = doc;
    for k in parents {
        v = step_mut(v, k);
    }
    match str_at(op, &["op"]) {
        "test" => assert_eq!(
            step_mut(v, last),
            s(op, &["value"]).unwrap(),
            "{where_}: test of {path} fails"
        ),
        "replace" => *step_mut(v, last) = s(op, &["value"]).unwrap().clone(),
        "remove" => match v {
            Value::Sequence(seq) => {
                seq.remove(last.parse::<usize>().unwrap());
            }
            Value::Mapping(m) => {
                m.remove(*last).expect("removed key exists");
            }
            _ => panic!("{where_}: cannot remove {path}"),
        },
        other => panic!("{where_}: op {other} is not checked here"),
    }
}

/// The base with the overlay in `deploy/k8s/{overlay}` applied as kustomize would (deletes
/// and JSON 6902 operations, their `test`s included).
fn apply_overlay(overlay: &str) -> BTreeMap<(String, String), Value> {
    let mut objects: BTreeMap<(String, String), Value> = k8s_docs()
        .into_iter()
        .map(|(_, d)| d)
        .filter(|d| str_at(d, &["kind"]) != "Kustomization")
        .map(|d| {
            let key = (
                str_at(&d, &["kind"]).to_owned(),
                str_at(&d, &["metadata", "name"]).to_owned(),
            );
            (key, d)
        })
        .collect();
    let path = repo().join(format!("deploy/k8s/{overlay}/kustomization.yaml"));
    let text = std::fs::read_to_string(path).unwrap();
    let k: Value = serde_yaml::from_str(&text).unwrap();
    assert_eq!(strings(s(&k, &["resources"])), [".."]);
    for p in s(&k, &["patches"]).and_then(Value::as_sequence).unwrap() {
        let patch: Value = serde_yaml::from_str(str_at(p, &["patch"])).unwrap();
        if let Some(target) = s(p, &["target"]) {
            let key = (
                str_at(target, &["kind"]).to_owned(),
                str_at(target, &["name"]).to_owned(),
            );
            let where_ = format!("{}/{}", key.0, key.1);
            let doc = objects
                .get_mut(&key)
                .unwrap_or_else(|| panic!("patch target {where_} is not in the base"));
            for op in patch.as_sequence().expect("json 6902 operations") {
                apply_op(doc, op, &where_);
            }
        } else {
            assert_eq!(str_at(&patch, &["$patch"]), "delete");
            let key = (
                str_at(&patch, &["kind"]).to_owned(),
                str_at(&patch, &["metadata", "name"]).to_owned(),
            );
            assert!(
                objects.remove(&key).is_some(),
                "deletes {key:?}, not in the base"
            );
        }
    }
    assert!(
        !objects.keys().any(|(_, n)| n == "replay-server"),
        "the {overlay} overlay keeps a replay server"
    );
    objects
}

/// Every workload of `objects`: a valid command line, the security settings, a Service
/// behind each address it dials, and a preset from configs/ whose name starts with
/// `family`; returns the workload names.
fn check_overlay_workloads(
    objects: &BTreeMap<(String, String), Value>,
    family: &str,
) -> Vec<String> {
    let presets = repo().join("configs");
    let mut workloads = Vec::new();
    for ((kind, name), obj) in objects {
        let Some(containers) = s(obj, &["spec", "template", "spec", "containers"]) else {
            continue;
        };
        for c in containers.as_sequence().unwrap() {
            workloads.push(name.clone());
            let args = strings(s(c, &["args"]));
            check_command(&format!("{kind}/{name}"), &args);
            let pod = s(obj, &["spec", "template", "spec"]).unwrap();
            check_k8s_security(&format!("{kind}/{name}"), pod, c, &args);
            for (host, _) in addresses(&args) {
                assert!(
                    objects.contains_key(&("Service".to_owned(), host.clone())),
                    "{kind}/{name} dials {host}, which the overlay has no Service for"
                );
            }
            let preset = s(c, &["env"])
                .and_then(Value::as_sequence)
                .unwrap()
                .iter()
                .find(|e| str_at(e, &["name"]) == "WARPZONE_PRESET")
                .map(|e| str_at(e, &["value"]).to_owned())
                .unwrap_or_else(|| panic!("{kind}/{name}: no WARPZONE_PRESET"));
            assert!(
                preset.starts_with(family) && presets.join(format!("{preset}.toml")).is_file(),
                "{kind}/{name}: preset {preset} is not a {family} preset in configs/"
            );
        }
    }
    workloads.sort();
    workloads
}

/// deploy/k8s/ppo leaves no replay server, nothing that dials one, and a PPO preset that
/// exists on every workload.
#[test]
fn the_ppo_overlay_drops_the_replay_server_and_sets_a_ppo_preset() {
    let objects = apply_overlay("ppo");
    assert_eq!(
        check_overlay_workloads(&objects, "ppo"),
        ["actor", "evaluator", "learner"]
    );
}

/// deploy/k8s/neat also drops the evaluator (a NEAT run publishes no weights to follow).
#[test]
fn the_neat_overlay_drops_replay_and_the_evaluator_and_sets_a_neat_preset() {
    let objects = apply_overlay("neat");
    assert_eq!(
        check_overlay_workloads(&objects, "neat"),
        ["actor", "learner"]
    );
}
