//! Field-by-field comparison of `env trace` output with a trace recorded from the peer
//! (tests/data/peer, made by scripts/peer/record_trace.py).

use serde_json::Value;
use std::path::PathBuf;

pub fn peer_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/data/peer")
}

/// Panics at the first step or field where `got` differs from the peer's trace `name`.
pub fn assert_matches_peer(name: &str, got: &str) {
    let expected = std::fs::read_to_string(peer_dir().join(format!("{name}.jsonl"))).unwrap();
    let got: Vec<&str> = got.lines().collect();
    let want: Vec<&str> = expected.lines().collect();
    assert_eq!(got.len(), want.len(), "{name}: step count differs");
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        let g: Value = serde_json::from_str(g).unwrap();
        let w: Value = serde_json::from_str(w).unwrap();
        let (gm, wm) = (g.as_object().unwrap(), w.as_object().unwrap());
        assert_eq!(
            gm.len(),
            wm.len(),
            "{name}: step {i} has other keys: {g} vs {w}"
        );
        for (k, wv) in wm {
            let gv = &gm[k];
            let same = match (gv.as_f64(), wv.as_f64()) {
                (Some(a), Some(b)) => a == b,
                _ => gv == wv,
            };
            assert!(
                same,
                "{name}: step {i} field {k}: warpzone {gv} vs peer {wv}\n  warpzone: {g}\n  peer:     {w}"
            );
        }
    }
}
