//! The fixtures the Python package's tests compare against
//! (python/tests/fixtures/selector_core.json): decisions and logits of every
//! shipped image on fixed feature streams, and the chunk executor's streamed
//! targets over fixed chunk streams, as selector-core gives them on the
//! host (the selector path of `host-harness eval`, and the executor the
//! firmware runs). pytest checks that `ksel` gives the same bits; this test
//! checks that the committed file is what the Rust code gives now.
//! `KSEL_WRITE_FIXTURES=1` rewrites it.
//!
//! Every input is an integer divided by a power of two, so NumPy builds the
//! same float32 bits (python/tests/streams.py holds the same formulas).

use std::path::{Path, PathBuf};

use selector_core::chunk::Row;
use selector_core::executor::{Board, Executor, Link, MAX_HIDDEN, MAX_INPUT};
use selector_core::link::{ExecutorConfig, HostMessage, McuMessage, ACTION_DIM};
use selector_core::{FeatureSet, Model, Scratch};
use serde_json::{json, Value};

const FIXTURE: &str = "python/tests/fixtures/selector_core.json";
/// Feature streams per image.
const STREAMS: u32 = 4;
/// Ticks per executor scenario.
const TICKS: u32 = 250;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// ACT's encoder output of stream `n`.
fn encoder(n: u32, len: usize) -> Vec<f32> {
    (0..len).map(|i| (((n as usize * 7919 + i * 13) % 2001) as f32 - 1000.0) / 256.0).collect()
}

/// Chunk `n`: K rows of 14 joint targets.
fn chunk(n: u32, k: usize) -> Vec<Row> {
    (0..k)
        .map(|t| std::array::from_fn(|j| (((n as usize * 37 + t * 11 + j * 5) % 301) as f32 - 150.0) / 128.0))
        .collect()
}

/// The joints measured after step `step`.
fn joints(step: u32) -> Row {
    std::array::from_fn(|j| (((step as usize * 3 + j) % 41) as f32 - 20.0) / 64.0)
}

fn bits(values: &[f32]) -> Vec<u32> {
    values.iter().map(|v| v.to_bits()).collect()
}

/// FNV-1a over the scenario's replies, as python/tests/streams.py computes it.
struct Digest(u64);

impl Digest {
    fn feed(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
        }
    }
}

/// The decisions of the image at `path` on the feature streams.
fn decisions(path: &Path) -> Value {
    let bytes = selector_core::encode::AlignedImage::read(path).unwrap();
    let model = Model::<MAX_INPUT, MAX_HIDDEN>::decode(bytes.as_bytes()).unwrap();
    let h = model.header().clone();
    let mut scratch = Box::new(Scratch::<MAX_INPUT, MAX_HIDDEN>::new());
    let mut input = vec![0f32; h.input_dim];
    let streams: Vec<Value> = (0..STREAMS)
        .map(|n| {
            let rows = if h.profile.features == FeatureSet::EncoderAndChunk {
                chunk(n, h.chunk_len as usize)
            } else {
                Vec::new()
            };
            let x = model.input_for(&encoder(n, h.encoder_dim()), &rows, &mut input).unwrap();
            let d = model.select(x, &mut scratch).unwrap();
            json!({ "k": d.k, "index": d.index, "logits_bits": bits(&d.logits) })
        })
        .collect();
    json!({ "image": path.strip_prefix(root()).unwrap().display().to_string(), "streams": streams })
}

struct Outbox(Vec<McuMessage>);
impl Link for Outbox {
    fn send(&mut self, m: &McuMessage) {
        self.0.push(m.clone());
    }
}
struct NoBoard;
impl Board for NoBoard {
    fn mark(&self) -> u32 {
        0
    }
    fn since(&self, _: u32) -> u32 {
        0
    }
    fn stack_high_water(&self) -> u32 {
        0
    }
}

/// One executor scenario: boot (with the image, if any), configure, the
/// first chunk, then `TICKS` ticks, each chunk asked for sent `latency`
/// ticks later; every reply goes into the digest.
fn scenario(name: &str, image: Option<&str>, config: ExecutorConfig, measured: bool) -> Value {
    let bytes = image.map(|p| Box::leak(Box::new(selector_core::encode::AlignedImage::read(&root().join(p)).unwrap())));
    let mut ex = Box::new(Executor::new());
    let boot = ex.boot(bytes.map_or(&[][..], |b| b.as_bytes()));
    let (k, encoder_dim) = (boot.chunk_len as usize, boot.encoder_dim());
    let mut out = Outbox(Vec::new());
    let mut send = |ex: &mut Executor, m: HostMessage<'_>| {
        ex.handle(m, &mut out, &NoBoard);
        std::mem::take(&mut out.0)
    };
    assert!(matches!(send(&mut ex, HostMessage::Configure(config))[..], [McuMessage::Configured { error: 0, .. }]));
    let mut digest = Digest(0xcbf2_9ce4_8422_2325);
    let (mut ks, mut starved, mut last) = (Vec::new(), 0u32, None);
    let mut feed = |replies: Vec<McuMessage>, ks: &mut Vec<u16>, starved: &mut u32, last: &mut Option<u32>| {
        // Steps as ksel.Step gives them: NeedChunk then a target, or alone.
        let mut step: Option<(u32, u16, [f32; ACTION_DIM], bool)> = None;
        let mut need = false;
        let mut any_step = false;
        for m in replies {
            match m {
                McuMessage::Decision { k, index, logits, .. } => {
                    ks.push(k);
                    digest.feed(b"D");
                    digest.feed(&k.to_le_bytes());
                    digest.feed(&u16::from(index).to_le_bytes());
                    logits.iter().for_each(|l| digest.feed(&l.to_bits().to_le_bytes()));
                }
                McuMessage::NeedChunk { .. } => (need, any_step) = (true, true),
                McuMessage::Target { index, step: s, q, .. } => (step, any_step) = (Some((s, index, q, false)), true),
                McuMessage::Starved { index, step: s, q, .. } => (step, any_step) = (Some((s, index, q, true)), true),
                other => panic!("{name}: unexpected {other:?}"),
            }
        }
        if !any_step {
            return;
        }
        digest.feed(b"S");
        let (s, i, q, hold) = step.map_or((u32::MAX, u16::MAX, None, false), |(s, i, q, h)| (s, i, Some(q), h));
        digest.feed(&s.to_le_bytes());
        digest.feed(&i.to_le_bytes());
        digest.feed(&[u8::from(need), u8::from(hold), u8::from(q.is_some())]);
        if let Some(q) = q {
            q.iter().for_each(|v| digest.feed(&v.to_bits().to_le_bytes()));
            *last = Some(s);
        }
        *starved += u32::from(hold);
    };
    // Chunk `n`'s actions and, with an image, its encoder features, as bytes.
    let message = |n: u32| -> (Vec<u8>, Vec<u8>) {
        let actions = chunk(n, k).iter().flatten().flat_map(|v| v.to_le_bytes()).collect();
        let features = encoder(n, encoder_dim).iter().flat_map(|v| v.to_le_bytes()).collect();
        (actions, features)
    };
    let (a, f) = message(0);
    let replies = send(&mut ex, HostMessage::Chunk { seq: 0, first_of_episode: true, features: &f, actions: &a });
    feed(replies, &mut ks, &mut starved, &mut last);
    let (mut n, mut pending) = (1u32, None);
    for t in 0..TICKS {
        let j: Vec<u8> = if measured { joints(t).iter().flat_map(|v| v.to_le_bytes()).collect() } else { Vec::new() };
        let replies = send(&mut ex, HostMessage::Tick { step: last.unwrap(), joints: &j });
        let need = replies.iter().any(|m| matches!(m, McuMessage::NeedChunk { .. }));
        feed(replies, &mut ks, &mut starved, &mut last);
        if need {
            // The chunk arrives after the d steps in flight: before the Tick
            // of the last of them (at once in the world that stops).
            pending = Some(t + u32::from(config.latency_steps.saturating_sub(1)));
        }
        if pending.is_some_and(|due| t >= due) {
            let (a, f) = message(n);
            let replies =
                send(&mut ex, HostMessage::Chunk { seq: n, first_of_episode: false, features: &f, actions: &a });
            feed(replies, &mut ks, &mut starved, &mut last);
            (n, pending) = (n + 1, None);
        }
    }
    json!({
        "name": name,
        "image": image,
        "max_k": config.max_k,
        "stale_threshold": config.stale_threshold,
        "stale_min_steps": config.stale_min_steps,
        "ensembled_fallback": config.ensembled_fallback,
        "latency_steps": config.latency_steps,
        "measured": measured,
        "ks": ks,
        "starved": starved,
        "digest": format!("{:016x}", digest.0),
    })
}

fn scenarios() -> Vec<Value> {
    let plain = ExecutorConfig::default();
    let d = |latency_steps: u16| ExecutorConfig { latency_steps, ..plain };
    let trigger = |latency_steps: u16| ExecutorConfig {
        max_k: 70,
        stale_threshold: Some(0.05),
        stale_min_steps: 10,
        ensembled_fallback: true,
        latency_steps,
    };
    vec![
        scenario("selector", Some("weights/selector/sim_transfer_cube_human.f32.ksel"), plain, false),
        scenario("selector under latency", Some("weights/selector/sim_transfer_cube_human.f32.ksel"), d(3), false),
        scenario("ensembled q8 selector", Some("weights/selector/sim_insertion_human.te.q8.ksel"), d(2), false),
        scenario("distilled selector", Some("weights/selector/sim_insertion_scripted.distill.f32.ksel"), d(6), false),
        scenario(
            "fixed rule",
            None,
            ExecutorConfig { max_k: 30, ensembled_fallback: true, latency_steps: 4, ..plain },
            false,
        ),
        scenario("vanilla under latency", None, d(5), false),
        scenario("trigger", None, trigger(0), true),
        scenario("trigger under latency", None, trigger(5), true),
    ]
}

#[test]
fn the_python_fixtures_are_what_selector_core_gives() {
    let mut images: Vec<PathBuf> = std::fs::read_dir(root().join("weights/selector"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "ksel"))
        .collect();
    images.sort();
    assert!(images.len() >= 12, "the shipped images were not found");
    let doc = json!({
        "about": "written by host-harness/tests/python_fixtures.rs (KSEL_WRITE_FIXTURES=1); read by python/tests",
        "decisions": images.iter().map(|p| decisions(p)).collect::<Vec<_>>(),
        "executor": scenarios(),
    });
    let text = serde_json::to_string_pretty(&doc).unwrap() + "\n";
    let path = root().join(FIXTURE);
    if std::env::var_os("KSEL_WRITE_FIXTURES").is_some() {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, &text).unwrap();
    }
    let committed = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{FIXTURE}: {e}; write it with KSEL_WRITE_FIXTURES=1"));
    assert!(committed == text, "{FIXTURE} is not what selector-core gives; rerun with KSEL_WRITE_FIXTURES=1");
    // The scenarios do what they are named for.
    let ex = &doc["executor"];
    assert!(ex.as_array().unwrap().iter().all(|s| s["ks"].as_array().unwrap().len() >= 2), "{ex}");
    assert!(ex[5]["starved"].as_u64().unwrap() > 0, "vanilla under latency never starved");
}
