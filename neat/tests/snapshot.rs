//! Checkpoints: a pool round-trips through JSON exactly (mid-generation too) and continues
//! as if never saved; inconsistent snapshots are refused saying what is wrong.

use serde_json::{Value, json};
use warpzone_neat::{NeatConfig, Pool, PoolSnapshot};

/// A pool a few generations in, with half of the current generation scored by awkward
/// 17-digit fitnesses.
fn pool() -> Pool {
    let config = NeatConfig {
        population: 24,
        ..NeatConfig::default()
    };
    let mut pool = Pool::new(config, 3, 2, 77).unwrap();
    for g in 0..5u64 {
        let ids: Vec<u64> = pool.genomes().iter().map(|m| m.id).collect();
        for id in ids {
            let f = ((id * 7919 + g) % 1000) as f64 / 3.0 + 0.1;
            pool.set_fitness(id, f).unwrap();
        }
        pool.next_generation().unwrap();
    }
    let ids: Vec<u64> = pool.genomes().iter().map(|m| m.id).step_by(2).collect();
    for id in ids {
        pool.set_fitness(id, 1.0 / (id as f64 + 3.0)).unwrap();
    }
    pool
}

fn finish_and_step(pool: &mut Pool, steps: usize) {
    for _ in 0..steps {
        for id in pool.pending().collect::<Vec<_>>() {
            pool.set_fitness(id, (id % 13) as f64 * 0.7).unwrap();
        }
        pool.next_generation().unwrap();
    }
}

#[test]
fn json_round_trip_is_exact_and_continues_identically() {
    let mut a = pool();
    let json = a.to_json().unwrap();
    let mut b = Pool::from_json(&json).unwrap();
    assert_eq!(a, b);
    assert_eq!(b.to_json().unwrap(), json, "byte-identical");
    let via_serde: Pool = serde_json::from_str(&serde_json::to_string(&a).unwrap()).unwrap();
    assert_eq!(via_serde, a);
    let mut c = Pool::from_snapshot(a.to_snapshot()).unwrap();
    finish_and_step(&mut a, 3);
    finish_and_step(&mut b, 3);
    finish_and_step(&mut c, 3);
    assert_eq!(a.to_json().unwrap(), b.to_json().unwrap());
    assert_eq!(a, c);
}

fn refused(edit: impl FnOnce(&mut Value)) -> String {
    let mut v: Value = serde_json::from_str(&pool().to_json().unwrap()).unwrap();
    edit(&mut v);
    Pool::from_json(&v.to_string()).unwrap_err().to_string()
}

#[test]
fn inconsistent_snapshots_are_refused_naming_the_problem() {
    let m = refused(|v| v["genomes"][0]["genome"]["connections"][0]["out_node"] = json!(9999));
    assert!(m.contains("out_node 9999, which names no node"), "{m}");
    let m = refused(|v| v["genomes"][1]["species"] = json!(123_456));
    assert!(
        m.contains("species 123456, which the snapshot does not list"),
        "{m}"
    );
    let m = refused(|v| {
        v["genomes"].as_array_mut().unwrap().pop();
    });
    assert!(m.contains("23 genomes but config.population is 24"), "{m}");
    let m = refused(|v| v["version"] = json!(2));
    assert!(m.contains("version is 2"), "{m}");
    let m = refused(|v| v["next_innovation"] = json!(1));
    assert!(m.contains("not below next_innovation 1"), "{m}");
    let m = refused(|v| v["next_genome_id"] = json!(0));
    assert!(m.contains("next_genome_id"), "{m}");
    let m = refused(|v| v["config"]["population"] = json!(1));
    assert!(m.contains("neat.population is 1"), "{m}");
    let m = refused(|v| v["config"]["speed"] = json!(1));
    assert!(m.contains("unknown field `speed`"), "{m}");
    let m = refused(|v| {
        // Genome 1 reuses genome 0's first innovation for another link.
        let first = v["genomes"][0]["genome"]["connections"][0].clone();
        let in_node = if first["in_node"] == json!(0) { 1 } else { 0 };
        v["genomes"][1]["genome"]["connections"] = json!([{
            "innovation": first["innovation"],
            "in_node": in_node,
            "out_node": 4,
            "weight": 0.5,
            "enabled": true,
        }]);
    });
    assert!(
        m.contains("in one genome and") && m.contains("must name one link"),
        "{m}"
    );
}

#[test]
fn a_bad_hall_of_fame_is_refused_and_an_old_checkpoint_has_none() {
    let hall = |v: &Value| v["hall_of_fame"].as_array().unwrap().len();
    let v: Value = serde_json::from_str(&pool().to_json().unwrap()).unwrap();
    assert!(hall(&v) >= 3, "the pool remembered its fittest games");
    let m = refused(|v| v["hall_of_fame"].as_array_mut().unwrap().swap(0, 2));
    assert!(m.contains("the hall of fame is not fittest first"), "{m}");
    let m = refused(|v| {
        let first = v["hall_of_fame"][0].clone();
        v["hall_of_fame"][1]["genome"] = first["genome"].clone();
        v["hall_of_fame"][1]["fitness"] = json!(-1.0e9);
    });
    assert!(m.contains("repeats an earlier entry's genes"), "{m}");
    let m = refused(|v| v["config"]["hall_of_fame"] = json!(1));
    assert!(m.contains("more than config.hall_of_fame 1"), "{m}");
    let m = refused(|v| v["hall_of_fame"][0]["generation"] = json!(99));
    assert!(
        m.contains("hall-of-fame genome") && m.contains("newer than the pool's counters"),
        "{m}"
    );
    // Checkpoints from before the hall of fame load with an empty one.
    let mut v = v;
    v.as_object_mut().unwrap().remove("hall_of_fame");
    v["config"].as_object_mut().unwrap().remove("hall_of_fame");
    let old = Pool::from_json(&v.to_string()).unwrap();
    assert!(old.hall_of_fame().is_empty());
    assert_eq!(
        old.config().hall_of_fame,
        NeatConfig::default().hall_of_fame
    );
}

#[test]
fn snapshots_built_in_code_are_checked_too() {
    let mut s: PoolSnapshot = pool().to_snapshot();
    s.genomes[2].fitness = Some(f64::NAN);
    let m = Pool::from_snapshot(s).unwrap_err().to_string();
    assert!(
        m.contains("fitness of genome") && m.contains("must be finite"),
        "{m}"
    );
    let mut s = pool().to_snapshot();
    s.species.push(s.species[0].clone());
    let m = Pool::from_snapshot(s).unwrap_err().to_string();
    assert!(m.contains("listed twice"), "{m}");
    let mut s = pool().to_snapshot();
    s.num_inputs = 4;
    let m = Pool::from_snapshot(s).unwrap_err().to_string();
    assert!(
        m.contains("has 3 inputs and 2 outputs, the pool 4 and 2"),
        "{m}"
    );
}
