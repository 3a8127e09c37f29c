//! Every fuzz target over its corpus, then over proptest's mutations of the corpus and arbitrary
//! bytes (`RELIGHT_FUZZ_CASES` cases a target, 1,000 by default). A failure prints the shrunk input:
//! save it under `corpus/<target>/regressions/` with the fix.

use proptest::prelude::*;

/// One edit of a corpus file.
#[derive(Clone, Debug)]
enum Mutation {
    /// Sets the byte at (position mod length).
    Set(usize, u8),
    /// Flips a bit.
    Flip(usize, u8),
    /// Inserts bytes.
    Insert(usize, Vec<u8>),
    /// Removes up to n bytes.
    Remove(usize, usize),
    /// Cuts the file.
    Truncate(usize),
    /// Writes a little-endian u32 (length and count fields): a small, a huge or a random value.
    Word(usize, u32),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Mutation::Set(i, b)),
        (any::<usize>(), 0u8..8).prop_map(|(i, b)| Mutation::Flip(i, b)),
        (
            any::<usize>(),
            proptest::collection::vec(any::<u8>(), 1..16)
        )
            .prop_map(|(i, v)| Mutation::Insert(i, v)),
        (any::<usize>(), 1usize..64).prop_map(|(i, n)| Mutation::Remove(i, n)),
        any::<usize>().prop_map(Mutation::Truncate),
        (
            any::<usize>(),
            prop_oneof![
                Just(0u32),
                Just(1),
                Just(u32::MAX),
                Just(1 << 31),
                any::<u32>()
            ]
        )
            .prop_map(|(i, w)| Mutation::Word(i, w)),
    ]
}

fn apply(mut bytes: Vec<u8>, mutations: &[Mutation]) -> Vec<u8> {
    for m in mutations {
        let n = bytes.len();
        match m {
            Mutation::Set(i, b) if n > 0 => bytes[i % n] = *b,
            Mutation::Flip(i, bit) if n > 0 => bytes[i % n] ^= 1 << bit,
            Mutation::Insert(i, v) => {
                let at = i % (n + 1);
                bytes.splice(at..at, v.iter().copied());
            }
            Mutation::Remove(i, k) if n > 0 => {
                let at = i % n;
                bytes.drain(at..(at + k).min(n));
            }
            Mutation::Truncate(i) => bytes.truncate(i % (n + 1)),
            Mutation::Word(i, w) if n >= 4 => {
                let at = i % (n - 3);
                bytes[at..at + 4].copy_from_slice(&w.to_le_bytes());
            }
            _ => {}
        }
    }
    bytes
}

/// A JSON value to put somewhere in a message: edge numbers, strings, and small structures.
fn json_leaf() -> impl Strategy<Value = serde_json::Value> {
    use serde_json::{json, Value};
    prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::Bool),
        prop_oneof![
            Just(0i64),
            Just(-1),
            Just(1),
            Just(4096),
            Just(4097),
            Just(1 << 31),
            Just(u32::MAX as i64),
            Just(i64::MAX),
            any::<i64>()
        ]
        .prop_map(|n| json!(n)),
        prop_oneof![
            Just(1e30f64),
            Just(-0.0),
            Just(1e-40),
            Just(0.5),
            any::<f64>()
        ]
        .prop_map(|f| serde_json::Number::from_f64(f).map_or(Value::Null, Value::Number)),
        "[a-z_]{0,12}".prop_map(Value::String),
        Just(json!([])),
        Just(json!({})),
        Just(json!([0, 0, 0])),
        Just(json!({"index": 0, "rgb": [1, 1, 1]})),
    ]
}

/// Replaces the `k`-th node (in a depth-first walk, modulo their count) of `value` by `leaf`.
fn replace_node(value: &mut serde_json::Value, k: usize, leaf: serde_json::Value) {
    fn count(v: &serde_json::Value) -> usize {
        1 + match v {
            serde_json::Value::Array(a) => a.iter().map(count).sum(),
            serde_json::Value::Object(o) => o.values().map(count).sum(),
            _ => 0,
        }
    }
    fn walk(v: &mut serde_json::Value, k: &mut usize, leaf: &mut Option<serde_json::Value>) {
        if *k == 0 {
            if let Some(l) = leaf.take() {
                *v = l;
            }
            return;
        }
        *k -= 1;
        match v {
            serde_json::Value::Array(a) => a.iter_mut().for_each(|c| walk(c, k, leaf)),
            serde_json::Value::Object(o) => o.values_mut().for_each(|c| walk(c, k, leaf)),
            _ => {}
        }
    }
    let mut k = k % count(value);
    walk(value, &mut k, &mut Some(leaf));
}

fn cases() -> u32 {
    std::env::var("RELIGHT_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1000)
}

fn fuzz(target: &str) {
    let corpus = relight_fuzz::corpus(target);
    assert!(!corpus.is_empty(), "{target} has no corpus");
    for (path, bytes) in &corpus {
        let accepted = relight_fuzz::run(target, bytes);
        let regression = path.parent().is_some_and(|p| p.ends_with("regressions"));
        assert!(
            accepted || regression,
            "the corpus seed {} is not accepted",
            path.display()
        );
    }
    let seeds: Vec<Vec<u8>> = corpus.into_iter().map(|(_, b)| b).collect();
    let config = ProptestConfig {
        cases: cases(),
        failure_persistence: None,
        ..ProptestConfig::default()
    };
    let n = seeds.len();
    let accepted = std::sync::atomic::AtomicU32::new(0);
    // Transport files end in a CRC-32 of everything before it, which rejects nearly every mutation
    // before the parser sees it: half the cases write the checksum the mutated bytes need.
    let checksummed = matches!(
        target,
        "transport" | "triple_transport" | "sh_transport" | "inout_transport" | "part_file"
    );
    proptest!(config, |(seed in 0..n, mutations in proptest::collection::vec(mutation(), 1..8), fix in any::<bool>())| {
        let mut bytes = apply(seeds[seed].clone(), &mutations);
        if checksummed && fix && bytes.len() >= 4 {
            let body = bytes.len() - 4;
            let crc = crc32fast::hash(&bytes[..body]);
            bytes[body..].copy_from_slice(&crc.to_le_bytes());
        }
        if relight_fuzz::run(target, &bytes) {
            accepted.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
    });
    eprintln!(
        "{target}: {} of {} mutated inputs accepted",
        accepted.into_inner(),
        cases()
    );
    if matches!(target, "control_message" | "render_request") {
        // Structure-aware: valid JSON with one to three of its values replaced.
        let config = ProptestConfig {
            cases: cases(),
            failure_persistence: None,
            ..ProptestConfig::default()
        };
        let accepted = std::sync::atomic::AtomicU32::new(0);
        proptest!(config, |(seed in 0..n, edits in proptest::collection::vec((any::<usize>(), json_leaf()), 1..4))| {
            let mut value: serde_json::Value = serde_json::from_slice(&seeds[seed]).unwrap();
            for (k, leaf) in edits {
                replace_node(&mut value, k, leaf);
            }
            if relight_fuzz::run(target, value.to_string().as_bytes()) {
                accepted.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            }
        });
        eprintln!(
            "{target}: {} of {} edited messages accepted",
            accepted.into_inner(),
            cases()
        );
    }
    let config = ProptestConfig {
        cases: cases() / 4,
        failure_persistence: None,
        ..ProptestConfig::default()
    };
    proptest!(config, |(bytes in proptest::collection::vec(any::<u8>(), 0..512))| {
        relight_fuzz::run(target, &bytes);
    });
}

#[test]
fn control_messages() {
    fuzz("control_message");
}

#[test]
fn render_requests() {
    fuzz("render_request");
}

#[test]
fn frame_headers() {
    fuzz("frame_header");
}

#[test]
fn transport_files() {
    fuzz("transport");
}

#[test]
fn triple_transport_files() {
    fuzz("triple_transport");
}

#[test]
fn sh_transport_files() {
    fuzz("sh_transport");
}

#[test]
fn inout_transport_files() {
    fuzz("inout_transport");
}

#[test]
fn part_files() {
    fuzz("part_file");
}

#[test]
fn environment_uploads() {
    fuzz("environment");
}

#[test]
fn api_key_files() {
    fuzz("api_keys");
}

#[test]
fn every_target_has_a_test() {
    let source = include_str!("targets.rs");
    for target in relight_fuzz::TARGETS {
        let call = format!("fuzz(\"{target}\");");
        assert!(source.contains(&call), "no test calls {call}");
        assert!(
            relight_fuzz::corpus(target)
                .iter()
                .any(|(p, _)| !p.to_string_lossy().contains("regressions")),
            "{target} has no corpus seed"
        );
    }
}
