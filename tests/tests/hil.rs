//! Host vs firmware: the same selector-core on x86_64 and on an emulated
//! Cortex-M4F (QEMU mps2-an386) gives bit-identical logits, and for an
//! ensembled chunk-feature image bit-identical targets; the executor
//! survives a faulty link; a corrupted image boots in fallback.

use std::collections::HashMap;

use host_harness::hil::checks::{bit_exact, bit_exact_on, read_features, write_flash};
use host_harness::hil::{FaultInjection, HilError, Mcu, McuOptions, StepReply, Target};
use selector_core::chunk::ensemble::{Ensemble, Weights, ACT_DECAY};
use selector_core::encode::AlignedImage;
use selector_core::limits::{
    FIRMWARE_MAX_CHUNK, FIRMWARE_MAX_HIDDEN, FIRMWARE_MAX_INPUT, INSTRUCTIONS_PER_TICK, SELECTOR_ENSEMBLE_ROWS,
    SELECTOR_ENSEMBLE_SLOTS,
};
use selector_core::link::{ChunkPart, Mode, ACTION_DIM};
use selector_core::testkit::{encode, features, random_params, Rng};
use selector_core::{Error, Execution, FeatureSet, Kind, Model, Profile, Scratch, PAPER_CANDIDATES};

/// CPU-preset-sized selector: d_model 256 -> D = 768, H = 256.
const CPU_D: usize = 768;
const CPU_H: usize = 256;

fn instructions_per_mac(r: &host_harness::hil::checks::BitExact) -> f64 {
    r.mean_ticks * INSTRUCTIONS_PER_TICK as f64 / r.macs as f64
}

#[test]
fn f32_logits_are_bit_exact_on_the_mcu() {
    let r = bit_exact(Kind::F32, CPU_D, CPU_H, 1000, 0xf32).unwrap();
    println!("f32 {CPU_D}x{CPU_H}: {r:?}, {:.2} instructions/MAC", instructions_per_mac(&r));
    assert_eq!(r.vectors, 1000);
    assert_eq!(r.mismatches, 0);
    assert_eq!(r.decision_mismatches, 0);
}

#[test]
fn q8_logits_are_bit_exact_on_the_mcu() {
    let r = bit_exact(Kind::Q8, CPU_D, CPU_H, 1000, 0x98).unwrap();
    println!("q8 {CPU_D}x{CPU_H}: {r:?}, {:.2} instructions/MAC", instructions_per_mac(&r));
    assert_eq!(r.vectors, 1000);
    assert_eq!(r.mismatches, 0);
    assert_eq!(r.decision_mismatches, 0);
}

/// Features recorded from ACT rollouts (tests/data/recorded, with its
/// provenance) through both image kinds: real inputs, not just random ones.
#[test]
fn recorded_features_are_bit_exact_on_the_mcu() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/recorded");
    let vectors = read_features(&dir.join("features.safetensors")).unwrap();
    assert!(vectors.len() >= 300, "only {} recorded vectors", vectors.len());
    for kind in ["f32", "q8"] {
        let image = AlignedImage::read(&dir.join(format!("selector.{kind}.ksel"))).unwrap();
        let r = bit_exact_on(&image, &vectors, &format!("recorded-{kind}")).unwrap();
        println!("recorded {kind}: {r:?}");
        assert_eq!(r.vectors, vectors.len());
        assert_eq!(r.mismatches, 0, "{kind}");
        assert_eq!(r.decision_mismatches, 0, "{kind}");
    }
}

fn random_chunk(rng: &mut Rng, k: usize) -> Vec<[f32; ACTION_DIM]> {
    (0..k).map(|_| std::array::from_fn(|_| rng.normal())).collect()
}

fn same_bits(a: &[f32; ACTION_DIM], b: &[f32; ACTION_DIM]) -> bool {
    a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

/// Checks that `t` is action `t.index` of chunk `t.seq` as sent.
fn assert_from_sent_chunk(t: &Target, sent: &HashMap<u32, Vec<[f32; ACTION_DIM]>>) {
    let chunk = sent.get(&t.seq).unwrap_or_else(|| panic!("target from chunk {} that was never sent", t.seq));
    let action = chunk.get(t.index as usize).unwrap_or_else(|| panic!("target index {} beyond chunk", t.index));
    assert!(same_bits(&t.q, action), "target {t:?} is not action {} of chunk {}", t.index, t.seq);
}

#[test]
fn executor_survives_a_faulty_link() {
    let mut rng = Rng(77);
    let params = random_params(&mut rng, CPU_D, CPU_H, &PAPER_CANDIDATES, 100);
    let cal = features(&mut rng, &params, 64);
    let image = encode(&params, Kind::Q8, &cal);
    let flash = write_flash(Some(image.as_bytes()), "faults").unwrap();
    let faults = FaultInjection { drop_frame: 0.01, corrupt_frame: 0.01, seed: 9 };
    let options = McuOptions { faults, reply_timeout: std::time::Duration::from_millis(300), ..McuOptions::default() };
    let mut mcu = Mcu::spawn(&flash, options).unwrap();
    assert_eq!(mcu.boot.mode, Mode::Adaptive);

    let mut sent: HashMap<u32, Vec<[f32; ACTION_DIM]>> = HashMap::new();
    let (mut seq, mut targets, mut starved, mut late) = (0u32, 0usize, 0usize, 0usize);
    let chunks = 40;
    let mut feats = features(&mut rng, &params, chunks).into_iter();
    while seq < chunks as u32 {
        let actions = random_chunk(&mut rng, 100);
        sent.insert(seq, actions.clone());
        let reply = mcu.chunk(seq, seq == 0, &feats.next().unwrap(), &actions).unwrap();
        assert_from_sent_chunk(&reply.target, &sent);
        let mut step = reply.target.step;
        targets += 1;
        loop {
            match mcu.tick(step).unwrap() {
                StepReply::Target(t) => {
                    assert_eq!(t.seq, seq);
                    assert!((t.index as u16) < reply.k, "executed past k'");
                    assert_from_sent_chunk(&t, &sent);
                    step = t.step;
                    targets += 1;
                }
                StepReply::NeedChunk(next) => {
                    assert_eq!(next, seq + 1);
                    // Every fifth chunk is late: the MCU keeps executing the
                    // buffered actions past k', and starves once they run out.
                    if seq % 5 == 4 {
                        loop {
                            late += 1;
                            match mcu.late(step).unwrap() {
                                StepReply::Target(t) => {
                                    assert_from_sent_chunk(&t, &sent);
                                    assert!(t.index >= reply.k, "a buffered action must come after k'");
                                    step = t.step;
                                }
                                StepReply::Starved(t) => {
                                    assert_from_sent_chunk(&t, &sent);
                                    assert_eq!(t.index, 99, "the held target is the chunk's last action");
                                    starved += 1;
                                    step = t.step;
                                    break;
                                }
                                StepReply::NeedChunk(_) => panic!("Late is never answered with NeedChunk"),
                            }
                        }
                        // The MCU is still waiting for the same chunk.
                        assert_eq!(mcu.tick(step).unwrap(), StepReply::NeedChunk(seq + 1));
                    }
                    break;
                }
                StepReply::Starved(_) => panic!("Tick is never answered with Starved"),
            }
        }
        seq += 1;
    }
    let counters = mcu.report().unwrap();
    let link = mcu.link_stats();
    println!("{targets} targets, {late} late steps, {starved} starved; MCU counters {counters:?}; host link {link:?}");
    assert!(link.tx_dropped + link.tx_corrupted + link.rx_dropped + link.rx_corrupted > 0, "no faults were injected");
    let mcu_bad = (counters.bad_cobs + counters.bad_crc + counters.oversized + counters.unknown) as u64;
    // A corrupted byte that becomes a delimiter splits one frame into two bad ones.
    assert!(
        mcu_bad >= link.tx_corrupted && mcu_bad <= 2 * link.tx_corrupted,
        "MCU counted {mcu_bad} bad frames for {} corrupted",
        link.tx_corrupted
    );
    assert_eq!(counters.starved as usize, starved);
    assert!(starved > 0);
}

#[test]
fn corrupted_image_boots_in_fixed_k_fallback() {
    let mut rng = Rng(5);
    let params = random_params(&mut rng, 64, 32, &PAPER_CANDIDATES, 100);
    let mut image = encode(&params, Kind::F32, &[]);
    let at = image.as_bytes().len() / 2;
    image.as_bytes_mut()[at] ^= 0x40;
    let flash = write_flash(Some(image.as_bytes()), "corrupted").unwrap();
    let mut mcu = Mcu::spawn(&flash, McuOptions::default()).unwrap();
    assert_eq!(mcu.boot.mode, Mode::Fallback);
    assert_eq!(mcu.boot.image_error, Error::CrcMismatch { stored: 0, computed: 0 }.code());

    // Fallback executes all K actions of each chunk, like vanilla ACT.
    let actions = random_chunk(&mut rng, 100);
    let sent = HashMap::from([(0u32, actions.clone())]);
    let reply = mcu.chunk(0, true, &[0.0; 64], &actions).unwrap();
    assert_eq!(reply.k, 100);
    assert!(reply.logits.is_empty());
    let mut step = reply.target.step;
    let mut executed = 1;
    while let StepReply::Target(t) = mcu.tick(step).unwrap() {
        assert_from_sent_chunk(&t, &sent);
        step = t.step;
        executed += 1;
    }
    assert_eq!(executed, 100);
}

#[test]
fn empty_slot_boots_in_fallback_and_rejects_bad_chunks() {
    let flash = write_flash(None, "empty").unwrap();
    let mut mcu = Mcu::spawn(&flash, McuOptions::default()).unwrap();
    assert_eq!(mcu.boot.mode, Mode::Fallback);
    assert_eq!(mcu.boot.image_error, Error::BadMagic.code());
    // A chunk of the wrong length is rejected, with the cause and the
    // number of values received ...
    let err = mcu.chunk(0, true, &[], &[[0.0; ACTION_DIM]; 99]).unwrap_err();
    assert!(err.to_string().contains("rejected"), "{err}");
    let length = Error::InputLength { expected: 0, found: 0 }.code();
    match err {
        HilError::Rejected { seq: 0, cause, part: ChunkPart::Actions, index } => {
            assert_eq!((cause, index), (length, 99 * ACTION_DIM as u32))
        }
        other => panic!("{other:?}"),
    }
    // ... and so is a NaN action, with its index.
    let mut bad = vec![[0.0; ACTION_DIM]; 100];
    bad[3][2] = f32::NAN;
    match mcu.chunk(0, true, &[], &bad).unwrap_err() {
        HilError::Rejected { seq: 0, cause, part: ChunkPart::Actions, index } => {
            assert_eq!(cause, Error::NonFiniteInput { index: 0 }.code());
            assert_eq!(index, 3 * ACTION_DIM as u32 + 2);
        }
        other => panic!("{other:?}"),
    }
    let counters = mcu.report().unwrap();
    // Each rejected chunk is counted once per copy received: a slow reply on a
    // loaded machine makes the host retransmit, and the copy counts too.
    let copies = 2 + mcu.link_stats().retransmissions;
    assert!((2..=copies).contains(&(counters.rejected as u64)), "{} rejected, {copies} sent", counters.rejected);
    assert_eq!(counters.unknown, 0, "a rejected chunk is not an unknown frame");
}

/// The console no longer shares the link: a clean run has no bad frame on
/// either side, and the firmware's boot line is in the console file.
#[test]
fn a_clean_run_has_no_bad_frames_and_the_console_reaches_its_file() {
    let flash = write_flash(None, "clean").unwrap();
    let console = flash.with_extension("clean.console.log");
    let _ = std::fs::remove_file(&console);
    let options = McuOptions { console_log: Some(console.clone()), ..McuOptions::default() };
    let mut mcu = Mcu::spawn(&flash, options).unwrap();
    let actions = vec![[0.5f32; ACTION_DIM]; 100];
    let reply = mcu.chunk(0, true, &[], &actions).unwrap();
    assert_eq!(mcu.finish_chunk(reply.target.step).unwrap(), 100, "99 targets, then NeedChunk");
    let counters = mcu.report().unwrap();
    let link = mcu.link_stats();
    println!("MCU counters {counters:?}; host link {link:?}");
    assert_eq!(link.frames_bad, 0, "every byte QEMU wrote to the link was a frame");
    assert_eq!(counters.bad_cobs + counters.bad_crc + counters.oversized + counters.unknown, 0);
    let text = mcu.console();
    assert!(text.contains("boot: no valid selector image (bad magic): fixed-k fallback, K = 100"), "console: {text:?}");
    drop(mcu);
    assert_eq!(std::fs::read_to_string(&console).unwrap(), text);
}

/// A request the firmware has no answer for (a Tick before any chunk) gets no
/// reply; the error must say that the firmware still answers a Sync, so the
/// two sides are out of step, rather than only that nothing came back.
#[test]
fn an_ignored_request_is_reported_as_out_of_step() {
    let flash = write_flash(None, "ignored").unwrap();
    let options =
        McuOptions { reply_timeout: std::time::Duration::from_millis(100), max_retries: 2, ..McuOptions::default() };
    let mut mcu = Mcu::spawn(&flash, options).unwrap();
    let err = mcu.tick(12_345).unwrap_err().to_string();
    println!("{err}");
    assert!(err.contains("no reply from the MCU to Tick { step: 12345, joints: [] } after 3 tries"), "{err}");
    assert!(err.contains("out of step"), "{err}");
    assert!(err.contains("NeedChunk { seq: 0 }"), "{err}");
    assert_eq!(mcu.link_stats().retransmissions, 2);
}

fn bits(q: &[f32; ACTION_DIM]) -> [u32; ACTION_DIM] {
    q.map(f32::to_bits)
}

/// An ensembled image on encoder and chunk features (random q8 weights,
/// K = 100, candidates 1, 30, 50, 100, D = 64 + 12) over three episodes of
/// random chunks: every decision and every target the MCU streams equals the
/// host's reference bit for bit. The reference is selector-core on the host:
/// `Model::input_for` and `select` for k', selector-core's `Ensemble` for
/// the targets within k', the newest chunk's raw action for a Late step.
#[test]
fn ensembled_chunk_feature_targets_equal_the_hosts_bit_for_bit() {
    const CANDIDATES: [u16; 4] = [1, 30, 50, 100];
    const K: usize = 100;
    const E: usize = 64;
    let profile = Profile { execution: Execution::Ensembled, features: FeatureSet::EncoderAndChunk };
    let mut rng = Rng(0xe45e);
    let mut params = random_params(&mut rng, E + 3 * CANDIDATES.len(), 32, &CANDIDATES, K as u16);
    params.profile = profile;
    // Normalise the chunk features by their spread over random chunks, as a
    // trained image would, so that they move the decisions.
    let samples: Vec<[f32; 12]> = (0..64)
        .map(|_| {
            let mut out = [0.0f32; 12];
            selector_core::chunk::features::compute(&random_chunk(&mut rng, K), &CANDIDATES, &mut out).unwrap();
            out
        })
        .collect();
    let norm = params.normalization.as_mut().unwrap();
    for j in 0..12 {
        let mean = samples.iter().map(|s| s[j]).sum::<f32>() / samples.len() as f32;
        let var = samples.iter().map(|s| (s[j] - mean) * (s[j] - mean)).sum::<f32>() / samples.len() as f32;
        norm.mean[E + j] = mean;
        norm.std[E + j] = var.sqrt().max(1e-3);
    }
    let calibration = features(&mut rng, &params, 64);
    let image = encode(&params, Kind::Q8, &calibration);
    let host = Model::<FIRMWARE_MAX_INPUT, FIRMWARE_MAX_HIDDEN>::decode(image.as_bytes()).unwrap();
    let mut scratch = Box::new(Scratch::<FIRMWARE_MAX_INPUT, FIRMWARE_MAX_HIDDEN>::new());
    let flash = write_flash(Some(image.as_bytes()), "ensembled").unwrap();
    let mut mcu = Mcu::spawn(&flash, McuOptions::default()).unwrap();
    assert_eq!(mcu.boot.mode, Mode::Adaptive);
    assert_eq!((mcu.profile(), mcu.boot.encoder_dim()), (profile, E));
    mcu.expect_profile(profile).unwrap();
    let refused = mcu.expect_profile(Profile::PAPER).unwrap_err();
    assert!(matches!(refused, HilError::ProfileMismatch { .. }), "{refused}");

    let mut ensemble = Box::new(Ensemble::<SELECTOR_ENSEMBLE_SLOTS, FIRMWARE_MAX_CHUNK, SELECTOR_ENSEMBLE_ROWS>::new());
    let weights = Weights::new(ACT_DECAY).unwrap();
    let (mut seq, mut step, mut averaged, mut late) = (0u32, 0u32, 0usize, 0usize);
    let mut ks = Vec::new();
    for _episode in 0..3 {
        for i in 0..7 {
            let rows = random_chunk(&mut rng, K);
            let encoder = features(&mut rng, &params, 1).remove(0)[..E].to_vec();
            let mut input = vec![0.0f32; host.header().input_dim];
            let want = host.select(host.input_for(&encoder, &rows, &mut input).unwrap(), &mut scratch).unwrap();
            let reply = mcu.chunk(seq, i == 0, &encoder, &rows).unwrap();
            assert_eq!((reply.index as usize, reply.k), (want.index, want.k), "chunk {seq}");
            assert_eq!(bits_of(&reply.logits), bits_of(&want.logits), "chunk {seq}");
            let k_prime = want.k as usize;
            ks.push(k_prime);
            // The host's side: the chunk starts at the step of its first target.
            let start = reply.target.step;
            assert_eq!(start, step, "chunk {seq} starts right after the previous target");
            if i == 0 {
                ensemble.clear();
            }
            ensemble.begin(start, K).unwrap().copy_from_slice(&rows);
            let mut t = reply.target;
            let mut asked = false;
            for j in 0..k_prime {
                assert_eq!((t.seq, t.index as usize, t.step), (seq, j, start + j as u32));
                let expect = ensemble.target(t.step, &weights).unwrap();
                assert_eq!(bits(&t.q), bits(&expect), "chunk {seq}, step {}", t.step);
                averaged += (ensemble.covering(t.step) > 1) as usize;
                match mcu.tick(t.step).unwrap() {
                    StepReply::Target(next) => t = next,
                    StepReply::NeedChunk(next) => {
                        assert_eq!((next, j + 1), (seq + 1, k_prime), "NeedChunk after the k'-th target");
                        asked = true;
                        break;
                    }
                    other => panic!("{other:?}"),
                }
            }
            assert!(asked, "chunk {seq}: a target beyond k' = {k_prime}");
            step = t.step + 1;
            // Once an episode the next chunk is late: past k' the MCU runs
            // the newest chunk's raw actions.
            if i == 3 && k_prime < K {
                match mcu.late(t.step).unwrap() {
                    StepReply::Target(l) => {
                        assert_eq!((l.index as usize, l.step), (k_prime, t.step + 1));
                        assert_eq!(bits(&l.q), bits(&rows[k_prime]), "a Late step is not ensembled");
                        step = l.step + 1;
                        late += 1;
                    }
                    other => panic!("{other:?}"),
                }
            }
            seq += 1;
        }
    }
    let counters = mcu.report().unwrap();
    println!("k' {ks:?}; {averaged} averaged targets, {late} late steps; MCU counters {counters:?}");
    assert_eq!(counters.rejected, 0);
    assert!(averaged > 0, "no target was averaged over two chunks");
    ks.sort_unstable();
    ks.dedup();
    assert!(ks.len() >= 2, "the selector always chose k' = {ks:?}");
}

fn bits_of(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}
