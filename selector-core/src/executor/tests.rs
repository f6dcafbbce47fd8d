//! Host unit tests of the executor, with a fake board and a recording link:
//! boot, chunk sequencing, NeedChunk/Tick ordering, retransmissions,
//! fallback, rejected chunks, Late and Starved, and frame counting; image
//! profiles: ensembled targets and chunk features against selector-core on
//! the host, episode starts, rejections that change nothing, profiles this
//! firmware cannot run.

use std::boxed::Box;
use std::cell::Cell;
use std::vec;
use std::vec::Vec;

use crate::chunk::ensemble::{Ensemble, Weights, ACT_DECAY};
use crate::chunk::Row;
use crate::encode::{encode_f32, AlignedImage, DenseParams, SelectorParams};
use crate::limits::SELECTOR_ENSEMBLE_ROWS;
use crate::link::{encode_frame, ChunkPart, ExecutorConfig, HostMessage, McuMessage, Mode, ACTION_DIM};
use crate::testkit::{self, Rng};
use crate::{Error, Execution, FeatureSet, Kind, Profile};

use super::{
    Board, Executor, Link, ENSEMBLE_ROWS, ENSEMBLE_SLOTS, FALLBACK_CHUNK, MAX_CHUNK, MAX_HIDDEN, MAX_INPUT,
    SELECTOR_SLOTS,
};

/// A board whose timer advances by a fixed step per mark and whose stack
/// probe returns a set value.
struct FakeBoard {
    now: Cell<u32>,
    ticks_per_select: u32,
    stack: u32,
}

impl FakeBoard {
    fn new() -> Self {
        FakeBoard { now: Cell::new(1000), ticks_per_select: 321, stack: 2048 }
    }
}

impl Board for FakeBoard {
    fn mark(&self) -> u32 {
        self.now.get()
    }
    fn since(&self, mark: u32) -> u32 {
        self.now.set(mark + self.ticks_per_select);
        self.now.get() - mark
    }
    fn stack_high_water(&self) -> u32 {
        self.stack
    }
}

/// Records every message sent.
#[derive(Default)]
struct FakeLink {
    sent: Vec<McuMessage>,
}

impl FakeLink {
    fn take(&mut self) -> Vec<McuMessage> {
        std::mem::take(&mut self.sent)
    }
}

impl Link for FakeLink {
    fn send(&mut self, message: &McuMessage) {
        self.sent.push(message.clone());
    }
}

const D: usize = 8;
const H: usize = 8;
const CANDIDATES: [u16; 3] = [1, 3, 5];
const K: u16 = 5;

/// An f32 image whose head always picks candidate `pick` (zero weights, a
/// bias that favours it), with chunk length `k`.
fn image(pick: usize, k: u16) -> &'static [u8] {
    let dense = |out_dim: usize, in_dim: usize| DenseParams {
        out_dim,
        in_dim,
        weight: vec![0.0; out_dim * in_dim],
        bias: vec![0.0; out_dim],
    };
    let mut head = dense(CANDIDATES.len(), H);
    head.bias[pick] = 10.0;
    let params = SelectorParams {
        chunk_len: k,
        candidates: CANDIDATES.to_vec(),
        normalization: None,
        layers: [dense(H, D), dense(H, H), dense(H, H), head],
        profile: Default::default(),
        provenance: None,
    };
    let image: &'static AlignedImage = Box::leak(Box::new(encode_f32(&params).unwrap()));
    image.as_bytes()
}

/// `k` actions, each filled with its own index, as LE bytes.
fn actions(k: usize) -> Vec<u8> {
    (0..k).flat_map(|i| [i as f32; ACTION_DIM]).flat_map(f32::to_le_bytes).collect()
}

fn features(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

struct Rig {
    exec: Box<Executor>,
    link: FakeLink,
    board: FakeBoard,
    /// What the executor sent after booting (Boot, NeedChunk).
    booted: Vec<McuMessage>,
}

impl Rig {
    fn boot(slot: &'static [u8]) -> Self {
        let mut exec = Box::new(Executor::new());
        exec.boot(slot);
        let mut link = FakeLink::default();
        exec.resend(&mut link);
        let booted = link.take();
        Rig { exec, link, board: FakeBoard::new(), booted }
    }
    fn send(&mut self, m: HostMessage<'_>) -> Vec<McuMessage> {
        self.exec.handle(m, &mut self.link, &self.board);
        self.link.take()
    }
    fn chunk(&mut self, seq: u32, f: &[u8], a: &[u8]) -> Vec<McuMessage> {
        self.send(HostMessage::Chunk { seq, first_of_episode: false, features: f, actions: a })
    }
    fn chunk_ep(&mut self, seq: u32, first: bool, f: &[u8], a: &[u8]) -> Vec<McuMessage> {
        self.send(HostMessage::Chunk { seq, first_of_episode: first, features: f, actions: a })
    }
    fn tick(&mut self, step: u32) -> Vec<McuMessage> {
        self.send(HostMessage::Tick { step, joints: &[] })
    }
    fn tick_measured(&mut self, step: u32, joints: &[f32; ACTION_DIM]) -> Vec<McuMessage> {
        let bytes: Vec<u8> = joints.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.send(HostMessage::Tick { step, joints: &bytes })
    }
}

fn target(m: &McuMessage) -> (u32, u16, u32, f32) {
    match m {
        McuMessage::Target { seq, index, step, q } => (*seq, *index, *step, q[0]),
        other => panic!("expected a Target, got {other:?}"),
    }
}

#[test]
fn boot_with_a_valid_image_is_adaptive_and_asks_for_chunk_0() {
    let rig = Rig::boot(image(1, K));
    let sent = rig.booted;
    assert_eq!(sent.len(), 2);
    match &sent[0] {
        McuMessage::Boot(info) => {
            assert_eq!(info.mode, Mode::Adaptive);
            assert_eq!(info.dims, [D as u32, H as u32, 3, K as u32]);
            assert_eq!(info.chunk_len, K);
            assert_eq!(info.image_error, 0);
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(sent[1], McuMessage::NeedChunk { seq: 0 });
}

#[test]
fn an_empty_slot_boots_in_fallback_with_the_decode_error() {
    static EMPTY: [u8; 64] = [0; 64];
    let rig = Rig::boot(&EMPTY);
    match &rig.booted[0] {
        McuMessage::Boot(info) => {
            assert_eq!(info.mode, Mode::Fallback);
            assert_eq!(info.kind, 255);
            assert_eq!(info.image_error, Error::BadMagic.code());
            assert_eq!(info.chunk_len as usize, FALLBACK_CHUNK);
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn an_image_with_k_above_the_buffer_boots_in_fallback() {
    let rig = Rig::boot(image(0, MAX_CHUNK as u16 + 1));
    match &rig.booted[0] {
        McuMessage::Boot(info) => {
            assert_eq!(info.mode, Mode::Fallback);
            let want = Error::DimensionOutOfRange { dim: crate::error::Dim::ChunkLen, value: 0, max: 0 };
            assert_eq!(info.image_error, want.code());
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_chunk_is_answered_by_its_decision_then_its_first_target() {
    let mut rig = Rig::boot(image(1, K));
    let reply = rig.chunk(0, &features(&[0.5; D]), &actions(K as usize));
    assert_eq!(reply.len(), 2);
    match &reply[0] {
        McuMessage::Decision { seq, index, k, logits, ticks } => {
            assert_eq!((*seq, *index, *k), (0, 1, CANDIDATES[1]));
            assert_eq!(logits.len(), 3);
            assert_eq!(*ticks, rig.board.ticks_per_select, "the selector is timed by the board");
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(target(&reply[1]), (0, 0, 0, 0.0));
    assert_eq!(rig.exec.counters.decisions, 1);
    assert_eq!(rig.exec.counters.select_ticks, rig.board.ticks_per_select as u64);
}

#[test]
fn ticks_stream_k_prime_targets_then_ask_for_the_next_chunk() {
    let mut rig = Rig::boot(image(1, K)); // k' = 3 of K = 5
    rig.chunk(0, &features(&[0.0; D]), &actions(K as usize));
    assert_eq!(target(&rig.tick(0)[0]), (0, 1, 1, 1.0));
    assert_eq!(target(&rig.tick(1)[0]), (0, 2, 2, 2.0));
    assert_eq!(rig.tick(2), [McuMessage::NeedChunk { seq: 1 }], "after the k'-th target");
    // The next chunk continues the global step count.
    let reply = rig.chunk(1, &features(&[0.0; D]), &actions(K as usize));
    assert_eq!(target(&reply[1]), (1, 0, 3, 0.0));
    assert_eq!(target(&rig.tick(3)[0]), (1, 1, 4, 1.0));
}

#[test]
fn a_tick_for_another_step_and_a_chunk_not_asked_for_are_ignored() {
    let mut rig = Rig::boot(image(2, K));
    assert!(rig.tick(0).is_empty(), "no chunk yet");
    assert!(rig.chunk(1, &features(&[0.0; D]), &actions(5)).is_empty(), "chunk 0 was asked for");
    rig.chunk(0, &features(&[0.0; D]), &actions(5));
    assert!(rig.tick(7).is_empty(), "step 0 is the one executed");
    assert!(rig.chunk(0, &features(&[1.0; D]), &actions(5)).len() == 2, "a repeat of chunk 0 is answered again");
    assert_eq!(rig.exec.counters.decisions, 1, "but not decided twice");
}

#[test]
fn a_retransmitted_request_gets_the_same_reply_without_new_work() {
    let mut rig = Rig::boot(image(2, K)); // k' = 5
    let first = rig.chunk(0, &features(&[0.0; D]), &actions(5));
    let again = rig.chunk(0, &features(&[0.0; D]), &actions(5));
    assert_eq!(first, again);
    assert_eq!(rig.exec.counters.decisions, 1);
    let t = rig.tick(0);
    assert_eq!(rig.tick(0), t, "a repeated Tick does not advance");
    assert_eq!(target(&rig.tick(1)[0]), (0, 2, 2, 2.0));
    // Sync repeats the last reply.
    let synced = rig.send(HostMessage::Sync);
    assert_eq!(target(&synced[0]), (0, 2, 2, 2.0));
}

#[test]
fn fallback_executes_all_k_actions_of_each_chunk() {
    static EMPTY: [u8; 16] = [0; 16];
    let mut rig = Rig::boot(&EMPTY);
    let reply = rig.chunk(0, &[], &actions(FALLBACK_CHUNK));
    match &reply[0] {
        McuMessage::Decision { k, logits, ticks, .. } => {
            assert_eq!(*k as usize, FALLBACK_CHUNK);
            assert!(logits.is_empty());
            assert_eq!(*ticks, 0);
        }
        other => panic!("{other:?}"),
    }
    let mut step = 0;
    let mut executed = 1;
    loop {
        let r = rig.tick(step);
        match &r[0] {
            McuMessage::Target { step: s, index, .. } => {
                assert_eq!(*index as usize, executed);
                step = *s;
                executed += 1;
            }
            McuMessage::NeedChunk { seq } => {
                assert_eq!(*seq, 1);
                break;
            }
            other => panic!("{other:?}"),
        }
    }
    assert_eq!(executed, FALLBACK_CHUNK);
    assert_eq!(rig.exec.counters.decisions, 0);
}

#[test]
fn a_non_finite_action_is_rejected_with_its_index_and_cause() {
    static EMPTY: [u8; 16] = [0; 16];
    let mut rig = Rig::boot(&EMPTY);
    let mut a = actions(FALLBACK_CHUNK);
    let at = 3 * ACTION_DIM + 2;
    a[at * 4..at * 4 + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    let reply = rig.chunk(0, &[], &a);
    assert_eq!(
        reply,
        [McuMessage::Rejected {
            seq: 0,
            error: Error::NonFiniteInput { index: 0 }.code(),
            part: ChunkPart::Actions,
            index: at as u32
        }]
    );
    assert_eq!(rig.exec.counters.rejected, 1);
    assert_eq!(rig.exec.counters.unknown, 0, "a rejection is not an unknown frame");
}

#[test]
fn a_chunk_of_the_wrong_length_is_rejected_with_the_length_received() {
    let mut rig = Rig::boot(image(0, K));
    let reply = rig.chunk(0, &features(&[0.0; D]), &actions(K as usize - 1));
    let code = Error::InputLength { expected: 0, found: 0 }.code();
    let want = (K as usize - 1) * ACTION_DIM;
    assert_eq!(reply, [McuMessage::Rejected { seq: 0, error: code, part: ChunkPart::Actions, index: want as u32 }]);
    let reply = rig.chunk(0, &features(&[0.0; D - 1]), &actions(K as usize));
    assert_eq!(reply, [McuMessage::Rejected { seq: 0, error: code, part: ChunkPart::Features, index: D as u32 - 1 }]);
    assert_eq!(rig.exec.counters.rejected, 2);
}

#[test]
fn a_non_finite_feature_is_rejected_with_its_index() {
    let mut rig = Rig::boot(image(0, K));
    let mut f = [0.25f32; D];
    f[5] = f32::INFINITY;
    let reply = rig.chunk(0, &features(&f), &actions(K as usize));
    let code = Error::NonFiniteInput { index: 0 }.code();
    assert_eq!(reply, [McuMessage::Rejected { seq: 0, error: code, part: ChunkPart::Features, index: 5 }]);
    assert_eq!(rig.exec.counters.decisions, 0, "no decision on bad features");
}

#[test]
fn a_rejected_chunk_keeps_the_buffer_and_may_be_sent_again_corrected() {
    let mut rig = Rig::boot(image(0, K)); // k' = 1 of K = 5
    rig.chunk(0, &features(&[0.0; D]), &actions(5));
    assert_eq!(rig.tick(0), [McuMessage::NeedChunk { seq: 1 }]);
    let mut bad = actions(5);
    bad[0..4].copy_from_slice(&f32::INFINITY.to_le_bytes());
    assert!(matches!(rig.chunk(1, &features(&[0.0; D]), &bad)[..], [McuMessage::Rejected { seq: 1, .. }]));
    // The buffered chunk 0 is intact: Late runs its actions past k'.
    assert_eq!(target(&rig.send(HostMessage::Late { step: 0 })[0]), (0, 1, 1, 1.0));
    // The same seq, corrected, is accepted (a rejection is not remembered as a request).
    let reply = rig.chunk(1, &features(&[0.0; D]), &actions(5));
    assert_eq!(target(&reply[1]), (1, 0, 2, 0.0));
}

#[test]
fn late_runs_buffered_actions_past_k_prime_then_starves_holding_the_last() {
    let mut rig = Rig::boot(image(1, K)); // k' = 3 of K = 5
    assert!(rig.send(HostMessage::Late { step: 0 }).is_empty(), "nothing to be late for yet");
    rig.chunk(0, &features(&[0.0; D]), &actions(5));
    assert!(rig.send(HostMessage::Late { step: 0 }).is_empty(), "no chunk is awaited yet");
    rig.tick(0);
    rig.tick(1);
    assert_eq!(rig.tick(2), [McuMessage::NeedChunk { seq: 1 }]);
    assert_eq!(target(&rig.send(HostMessage::Late { step: 2 })[0]), (0, 3, 3, 3.0));
    assert_eq!(target(&rig.send(HostMessage::Late { step: 3 })[0]), (0, 4, 4, 4.0));
    match &rig.send(HostMessage::Late { step: 4 })[..] {
        [McuMessage::Starved { seq: 0, index: 4, step: 5, q }] => assert_eq!(q[0], 4.0),
        other => panic!("{other:?}"),
    }
    assert_eq!(rig.exec.counters.starved, 1);
    // Still waiting for chunk 1: a Tick asks for it again.
    assert_eq!(rig.tick(5), [McuMessage::NeedChunk { seq: 1 }]);
}

/// A frame's bytes without the delimiter.
fn frame_of<T: serde_like::Frameable>(m: &T) -> Vec<u8> {
    m.frame()
}

mod serde_like {
    use super::*;
    /// Both sides' messages, framed as the link does.
    pub trait Frameable {
        fn frame(&self) -> Vec<u8>;
    }
    impl Frameable for HostMessage<'_> {
        fn frame(&self) -> Vec<u8> {
            let (mut scratch, mut out) = ([0u8; 512], [0u8; 600]);
            let f = encode_frame(self, &mut scratch, &mut out).unwrap();
            f[..f.len() - 1].to_vec()
        }
    }
    impl Frameable for McuMessage {
        fn frame(&self) -> Vec<u8> {
            let (mut scratch, mut out) = ([0u8; 512], [0u8; 600]);
            let f = encode_frame(self, &mut scratch, &mut out).unwrap();
            f[..f.len() - 1].to_vec()
        }
    }
}

#[test]
fn frames_are_counted_by_outcome() {
    let mut rig = Rig::boot(image(1, K));
    let boot_reply = rig.booted.clone();
    let sync = frame_of(&HostMessage::Sync);
    // A frame the MCU itself would send (NeedChunk { seq: 0 } has the bytes
    // of Tick { step: 0 }): the wrong direction, counted, never handled.
    let wrong = frame_of(&McuMessage::NeedChunk { seq: 0 });
    let mut bad_crc = sync.clone();
    let last = bad_crc.len() - 1;
    bad_crc[last] ^= 0x01;
    let Rig { exec, link, board, .. } = &mut rig;
    exec.receive_frame(&mut sync.clone(), link, board);
    assert_eq!(link.take(), boot_reply, "Sync is answered with the last reply");
    exec.receive_frame(&mut wrong.clone(), link, board);
    exec.receive_frame(&mut bad_crc, link, board);
    exec.receive_frame(&mut [1, 1, 1], link, board);
    exec.frame_oversized();
    let c = exec.counters;
    assert_eq!((c.frames_ok, c.unknown, c.bad_crc, c.bad_cobs, c.oversized), (1, 1, 1, 1, 1));
    assert!(link.take().is_empty(), "bad frames get no reply");
}

#[test]
fn report_carries_the_counters_and_the_boards_stack_high_water() {
    let mut rig = Rig::boot(image(1, K));
    rig.board.stack = 3196;
    rig.chunk(0, &features(&[0.0; D]), &actions(5));
    match &rig.send(HostMessage::Report)[..] {
        [McuMessage::Report(c)] => {
            assert_eq!(c.stack_high_water, 3196);
            assert_eq!(c.decisions, 1);
        }
        other => panic!("{other:?}"),
    }
    // Report is not a request: the next Tick is still answered.
    assert_eq!(target(&rig.tick(0)[0]), (0, 1, 1, 1.0));
}

/// Encodes an f32 image and leaks it, as the firmware's flash slot would hold it.
fn leak(params: &SelectorParams) -> &'static [u8] {
    let image: &'static AlignedImage = Box::leak(Box::new(encode_f32(params).unwrap()));
    image.as_bytes()
}

const ENSEMBLED_ON_CHUNK: Profile = Profile { execution: Execution::Ensembled, features: FeatureSet::EncoderAndChunk };

/// An f32 image whose k' is scripted by the input: the hidden layers pass
/// the first D_ENC inputs through unchanged (identity weights, ReLU on
/// non-negative values) and ignore the chunk features, and the head's logit
/// c is 10 x input c. A one-hot input at c picks candidate c.
fn scripted(profile: Profile, candidates: &[u16], k: u16) -> &'static [u8] {
    let c = candidates.len();
    let d = D + profile.features.chunk_inputs(c);
    let layer = |out_dim: usize, in_dim: usize, gain: f32| {
        let mut weight = vec![0.0; out_dim * in_dim];
        for i in 0..out_dim.min(in_dim).min(D) {
            weight[i * in_dim + i] = gain;
        }
        DenseParams { out_dim, in_dim, weight, bias: vec![0.0; out_dim] }
    };
    leak(&SelectorParams {
        chunk_len: k,
        candidates: candidates.to_vec(),
        normalization: None,
        layers: [layer(H, d, 1.0), layer(H, H, 1.0), layer(H, H, 1.0), layer(c, H, 10.0)],
        profile,
        provenance: None,
    })
}

/// Encoder features that make [`scripted`] pick candidate `pick`.
fn pick(pick: usize) -> Vec<u8> {
    let mut f = [0.0f32; D];
    f[pick] = 1.0;
    features(&f)
}

fn random_rows(rng: &mut Rng, k: usize) -> Vec<Row> {
    (0..k).map(|_| std::array::from_fn(|_| rng.normal())).collect()
}

fn bytes_of(rows: &[Row]) -> Vec<u8> {
    rows.iter().flatten().flat_map(|v| v.to_le_bytes()).collect()
}

fn target_q(m: &McuMessage) -> (u32, Row) {
    match m {
        McuMessage::Target { step, q, .. } => (*step, *q),
        other => panic!("expected a Target, got {other:?}"),
    }
}

fn bits(q: &Row) -> [u32; ACTION_DIM] {
    q.map(f32::to_bits)
}

/// The host's side of an ensembled image: selector-core's own Ensemble, of
/// the selector's size, fed the same chunks at the same steps.
struct Reference {
    chunks: Box<Ensemble<SELECTOR_SLOTS, MAX_CHUNK, SELECTOR_ENSEMBLE_ROWS>>,
    weights: Weights<SELECTOR_SLOTS>,
}

impl Reference {
    fn new() -> Self {
        Reference { chunks: Box::new(Ensemble::new()), weights: Weights::new(ACT_DECAY).unwrap() }
    }
    fn add(&mut self, start: u32, first: bool, rows: &[Row]) {
        if first {
            self.chunks.clear();
        }
        self.chunks.begin(start, rows.len()).unwrap().copy_from_slice(rows);
    }
    fn target(&self, step: u32) -> Row {
        self.chunks.target(step, &self.weights).unwrap()
    }
}

/// What [`run_scripted`] saw.
struct Run {
    /// The step after the last target.
    next_step: u32,
    /// Targets averaged over more than one chunk.
    averaged: usize,
    /// Targets of a step that more chunks of the episode covered than an
    /// image's buffer holds (so the oldest had been dropped).
    beyond_slots: usize,
}

/// Runs chunks with the scripted k' on `rig`, comparing every target with
/// `reference`; `first` marks the chunks that start an episode.
fn run_scripted(rig: &mut Rig, reference: &mut Reference, script: &[(usize, bool)], k: usize, rng: &mut Rng) -> Run {
    let mut step = rig.exec.next_step();
    let mut run = Run { next_step: step, averaged: 0, beyond_slots: 0 };
    let mut episode: Vec<u32> = Vec::new();
    for (seq, &(choice, first)) in script.iter().enumerate() {
        if first {
            episode.clear();
        }
        episode.push(step);
        let rows = random_rows(rng, k);
        let reply = rig.chunk_ep(seq as u32, first, &pick(choice), &bytes_of(&rows));
        let k_prime = match &reply[0] {
            McuMessage::Decision { k, .. } => *k as usize,
            other => panic!("chunk {seq}: {other:?}"),
        };
        assert_eq!(k_prime, CANDIDATES[choice] as usize);
        reference.add(step, first, &rows);
        let mut got = vec![target_q(&reply[1])];
        for _ in 1..k_prime {
            got.push(target_q(&rig.tick(got.last().unwrap().0)[0]));
        }
        for (i, (s, q)) in got.iter().enumerate() {
            assert_eq!(*s, step + i as u32);
            assert_eq!(bits(q), bits(&reference.target(*s)), "chunk {seq}, step {s}");
            run.averaged += (reference.chunks.covering(*s) > 1) as usize;
            let sent = episode.iter().filter(|&&start| *s >= start && *s < start + k as u32).count();
            run.beyond_slots += (sent > SELECTOR_SLOTS) as usize;
        }
        step += k_prime as u32;
        assert_eq!(rig.tick(step - 1), [McuMessage::NeedChunk { seq: seq as u32 + 1 }]);
    }
    run.next_step = step;
    run
}

#[test]
fn ensembled_targets_equal_selector_cores_ensemble_for_a_scripted_k_prime() {
    // K = 5 with k' in {1, 3, 5}: up to 5 chunks cover a step, one more than
    // the slots, so the oldest is dropped at times, on both sides alike.
    let profile = Profile { execution: Execution::Ensembled, features: FeatureSet::Encoder };
    let mut rig = Rig::boot(scripted(profile, &CANDIDATES, K));
    let mut reference = Reference::new();
    // Candidate indices (k' = 1, 3, 5); the second episode starts at chunk 13.
    let picks = [0, 1, 0, 0, 2, 1, 0, 0, 0, 0, 0, 0, 1, 2, 2, 0, 0, 1];
    let script: Vec<(usize, bool)> = picks.iter().enumerate().map(|(i, &c)| (c, i == 0 || i == 13)).collect();
    let mut rng = Rng(11);
    let run = run_scripted(&mut rig, &mut reference, &script, K as usize, &mut rng);
    assert!(run.averaged > 10, "only {} targets were averaged", run.averaged);
    assert!(run.beyond_slots > 0, "the script never filled the slots");
}

#[test]
fn an_episode_start_clears_the_buffered_chunks() {
    let profile = Profile { execution: Execution::Ensembled, features: FeatureSet::Encoder };
    let mut rng = Rng(3);
    let (a, b) = (random_rows(&mut rng, K as usize), random_rows(&mut rng, K as usize));
    for first in [false, true] {
        let mut rig = Rig::boot(scripted(profile, &CANDIDATES, K));
        rig.chunk_ep(0, true, &pick(1), &bytes_of(&a)); // k' = 3
        rig.tick(0);
        rig.tick(1);
        assert_eq!(rig.tick(2), [McuMessage::NeedChunk { seq: 1 }]);
        let reply = rig.chunk_ep(1, first, &pick(1), &bytes_of(&b));
        let (step, q) = target_q(&reply[1]);
        assert_eq!(step, 3);
        let mut reference = Reference::new();
        reference.add(0, true, &a);
        reference.add(3, first, &b);
        assert_eq!(bits(&q), bits(&reference.target(3)));
        if first {
            assert_eq!(bits(&q), bits(&b[0]), "a new episode starts from its own chunk alone");
        } else {
            assert_ne!(bits(&q), bits(&b[0]), "within an episode the earlier chunk is averaged in");
        }
    }
}

#[test]
fn plain_images_ignore_the_episode_flag_and_emit_raw_actions() {
    let mut rng = Rng(4);
    let rows = random_rows(&mut rng, K as usize);
    let mut rig = Rig::boot(scripted(Profile::PAPER, &CANDIDATES, K));
    for (seq, first) in [(0u32, true), (1, false), (2, true)] {
        let reply = rig.chunk_ep(seq, first, &pick(1), &bytes_of(&rows));
        let mut got = vec![target_q(&reply[1])];
        got.push(target_q(&rig.tick(got[0].0)[0]));
        got.push(target_q(&rig.tick(got[1].0)[0]));
        for (i, (_, q)) in got.iter().enumerate() {
            assert_eq!(bits(q), bits(&rows[i]));
        }
        assert_eq!(rig.tick(got[2].0), [McuMessage::NeedChunk { seq: seq + 1 }]);
    }
}

#[test]
fn late_in_ensembled_mode_runs_the_newest_chunks_raw_actions() {
    let profile = Profile { execution: Execution::Ensembled, features: FeatureSet::Encoder };
    let mut rig = Rig::boot(scripted(profile, &CANDIDATES, K));
    let mut rng = Rng(5);
    let (a, b) = (random_rows(&mut rng, K as usize), random_rows(&mut rng, K as usize));
    rig.chunk_ep(0, true, &pick(0), &bytes_of(&a)); // k' = 1
    rig.tick(0);
    rig.chunk_ep(1, false, &pick(0), &bytes_of(&b)); // k' = 1, averaged with a
    assert_eq!(rig.tick(1), [McuMessage::NeedChunk { seq: 2 }]);
    for (i, step) in (1..K as u32).zip(1u32..) {
        let (s, q) = target_q(&rig.send(HostMessage::Late { step })[0]);
        assert_eq!((s, bits(&q)), (step + 1, bits(&b[i as usize])));
    }
}

/// Random f32 and q8 images (testkit) that read the chunk: each decision's
/// logits equal, bit for bit, the host's `select` on `input_for`'s input.
#[test]
fn chunk_feature_images_decide_on_encoder_and_chunk_features() {
    let candidates = [1u16, 30, 50, 100];
    let (k, e) = (100usize, 40usize);
    for (kind, seed) in [(Kind::F32, 21u64), (Kind::Q8, 22)] {
        let mut rng = Rng(seed);
        let mut params = testkit::random_params(&mut rng, e + 3 * candidates.len(), 32, &candidates, k as u16);
        params.profile = ENSEMBLED_ON_CHUNK;
        let calibration = testkit::features(&mut rng, &params, 64);
        let image: &'static AlignedImage = Box::leak(Box::new(testkit::encode(&params, kind, &calibration)));
        let host = crate::Model::<MAX_INPUT, MAX_HIDDEN>::decode(image.as_bytes()).unwrap();
        assert_eq!(host.header().encoder_dim(), e);
        let mut scratch = Box::new(crate::Scratch::<MAX_INPUT, MAX_HIDDEN>::new());
        let mut rig = Rig::boot(image.as_bytes());
        match &rig.booted[0] {
            McuMessage::Boot(info) => {
                assert_eq!((info.mode, info.profile, info.encoder_dim()), (Mode::Adaptive, ENSEMBLED_ON_CHUNK, e));
            }
            other => panic!("{other:?}"),
        }
        let encoder = testkit::features(&mut rng, &params, 1).remove(0)[..e].to_vec();
        let mut logits_seen = Vec::new();
        for seq in 0..6u32 {
            // The same encoder features each time: only the chunk moves the logits.
            let rows: Vec<Row> = random_rows(&mut rng, k).iter().map(|r| r.map(|v| v * (1 + seq) as f32)).collect();
            let mut input = vec![0.0f32; host.header().input_dim];
            let want = host.select(host.input_for(&encoder, &rows, &mut input).unwrap(), &mut scratch).unwrap();
            let reply = rig.chunk_ep(seq, seq == 0, &features(&encoder), &bytes_of(&rows));
            match &reply[0] {
                McuMessage::Decision { index, k, logits, .. } => {
                    assert_eq!((*index as usize, *k), (want.index, want.k), "{kind:?} chunk {seq}");
                    assert_eq!(
                        logits.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                        want.logits.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                        "{kind:?} chunk {seq}"
                    );
                    logits_seen.push(logits.clone());
                }
                other => panic!("{other:?}"),
            }
            let mut step = target_q(&reply[1]).0;
            while let [McuMessage::Target { step: s, .. }] = rig.tick(step)[..] {
                step = s;
            }
        }
        assert!(logits_seen.windows(2).any(|w| w[0] != w[1]), "{kind:?}: the chunk features never changed a logit");
    }
}

/// A chunk rejected for a NaN action, a wrong feature count or an
/// overflowing chunk feature leaves everything as it was: the next good
/// chunk's targets equal the reference that never saw the bad one.
#[test]
fn a_rejected_chunk_leaves_the_ensemble_and_the_steps_unchanged() {
    let mut rig = Rig::boot(scripted(ENSEMBLED_ON_CHUNK, &CANDIDATES, K));
    let mut reference = Reference::new();
    let mut rng = Rng(8);
    let step = run_scripted(&mut rig, &mut reference, &[(1, true), (0, false)], K as usize, &mut rng).next_step;
    let decisions = rig.exec.counters.decisions;

    let good = random_rows(&mut rng, K as usize);
    let mut nan = bytes_of(&good);
    nan[(2 * ACTION_DIM + 5) * 4..][..4].copy_from_slice(&f32::NAN.to_le_bytes());
    let code = Error::NonFiniteInput { index: 0 }.code();
    let want = McuMessage::Rejected { seq: 2, error: code, part: ChunkPart::Actions, index: 2 * ACTION_DIM as u32 + 5 };
    assert_eq!(rig.chunk(2, &pick(2), &nan), [want]);
    // All D inputs sent, where the image computes the last 9 itself.
    let length = Error::InputLength { expected: 0, found: 0 }.code();
    let full = features(&[0.0; D + 9]);
    let want = McuMessage::Rejected { seq: 2, error: length, part: ChunkPart::Features, index: D as u32 + 9 };
    assert_eq!(rig.chunk(2, &full, &bytes_of(&good)), [want]);
    // Finite actions whose difference overflows: a non-finite chunk feature, named by its input index.
    let mut huge = good.clone();
    huge[1][0] = f32::MAX;
    huge[0][0] = -f32::MAX;
    match &rig.chunk(2, &pick(2), &bytes_of(&huge))[..] {
        [McuMessage::Rejected { seq: 2, error, part: ChunkPart::Features, index }] => {
            assert_eq!(*error, code);
            assert!(*index as usize >= D, "a chunk feature, not an encoder one: {index}");
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(rig.exec.counters.rejected, 3);
    assert_eq!(rig.exec.counters.decisions, decisions, "no rejected chunk was decided");
    assert_eq!(rig.exec.next_step(), step, "no step was taken");
    // The good chunk now: k' = 5, each target as if the bad ones never came.
    let reply = rig.chunk(2, &pick(2), &bytes_of(&good));
    reference.add(step, false, &good);
    let mut got = vec![target_q(&reply[1])];
    for _ in 1..5 {
        got.push(target_q(&rig.tick(got.last().unwrap().0)[0]));
    }
    for (i, (s, q)) in got.iter().enumerate() {
        assert_eq!(*s, step + i as u32);
        assert_eq!(bits(q), bits(&reference.target(*s)));
    }
}

#[test]
fn the_boot_report_carries_the_profile_the_firmware_runs() {
    for execution in [Execution::Plain, Execution::Ensembled] {
        for features in [FeatureSet::Encoder, FeatureSet::EncoderAndChunk] {
            let profile = Profile { execution, features };
            let rig = Rig::boot(scripted(profile, &CANDIDATES, K));
            match &rig.booted[0] {
                McuMessage::Boot(info) => {
                    assert_eq!((info.mode, info.profile), (Mode::Adaptive, profile));
                    assert_eq!(info.encoder_dim(), D);
                    assert_eq!(rig.exec.weights.is_some(), execution == Execution::Ensembled);
                }
                other => panic!("{other:?}"),
            }
        }
    }
    static EMPTY: [u8; 16] = [0; 16];
    match &Rig::boot(&EMPTY).booted[0] {
        McuMessage::Boot(info) => assert_eq!(info.profile, Profile::PAPER, "fallback runs plain on nothing"),
        other => panic!("{other:?}"),
    }
}

/// A chunk-feature image with K = 1 has no speed at any cut: the firmware
/// cannot compute its input, so it boots in fallback and says why.
#[test]
fn a_chunk_feature_image_with_k_1_boots_in_fallback() {
    let rig = Rig::boot(scripted(ENSEMBLED_ON_CHUNK, &[1], 1));
    match &rig.booted[0] {
        McuMessage::Boot(info) => {
            assert_eq!((info.mode, info.profile), (Mode::Fallback, Profile::PAPER));
            assert_eq!(info.image_error, Error::ChunkLength { len: 0, min: 0, max: 0 }.code());
        }
        other => panic!("{other:?}"),
    }
}

/// Sent to a chunk-feature image, a plain image's Chunk (all D inputs) is
/// rejected, and so is a chunk-feature image's Chunk (the encoder inputs
/// only) sent to a plain one: neither is run on an input it was not made for.
#[test]
fn a_chunk_for_the_other_feature_set_is_rejected() {
    let length = Error::InputLength { expected: 0, found: 0 }.code();
    let on_encoder = Profile { execution: Execution::Ensembled, features: FeatureSet::Encoder };
    let mut rig = Rig::boot(scripted(on_encoder, &CANDIDATES, K));
    let reply = rig.chunk(0, &features(&[0.0; D - 3]), &actions(K as usize));
    assert_eq!(reply, [McuMessage::Rejected { seq: 0, error: length, part: ChunkPart::Features, index: D as u32 - 3 }]);
    let mut rig = Rig::boot(scripted(ENSEMBLED_ON_CHUNK, &CANDIDATES, K));
    let reply = rig.chunk(0, &features(&[0.0; D + 9]), &actions(K as usize));
    assert_eq!(reply, [McuMessage::Rejected { seq: 0, error: length, part: ChunkPart::Features, index: D as u32 + 9 }]);
    assert_eq!(rig.exec.counters.decisions, 0);
}

/// The stale-plan trigger on the MCU: a measured joint whose tracking error
/// jumps ends the chunk at that Tick (never before the minimum), the cap
/// shortens k', joints that cannot be used are counted and change nothing,
/// and a bad threshold is refused, keeping the configuration in force.
#[test]
fn the_stale_plan_trigger_ends_a_chunk_when_the_measured_joints_leave_the_plan() {
    static EMPTY: [u8; 64] = [0; 64];
    let mut rig = Rig::boot(&EMPTY); // fallback: K = FALLBACK_CHUNK
    let config =
        ExecutorConfig { max_k: 8, stale_threshold: Some(0.5), stale_min_steps: 3, ..ExecutorConfig::default() };
    assert_eq!(rig.send(HostMessage::Configure(config)), vec![McuMessage::Configured { config, error: 0 }]);
    let bad = ExecutorConfig { stale_threshold: Some(f32::NAN), ..config };
    assert_eq!(
        rig.send(HostMessage::Configure(bad)),
        vec![McuMessage::Configured { config, error: Error::InvalidTriggerThreshold.code() }]
    );

    let a = actions(FALLBACK_CHUNK);
    let sent = rig.chunk(0, &[], &a);
    assert!(matches!(sent[0], McuMessage::Decision { k: 8, .. }), "the cap: {:?}", sent[0]);
    // The joints track each target with a constant lag of 0.1: no cut.
    let lagging = |t: f32| [t - 0.1; ACTION_DIM];
    assert_eq!(target(&rig.tick_measured(0, &lagging(0.0))[0]).2, 1);
    // A joint blocked from step 1 on (error 0.1 -> 0.7): two steps have run,
    // fewer than the minimum of 3, so step 1's Tick still gets a target ...
    let mut blocked = lagging(1.0);
    blocked[4] -= 0.6;
    assert_eq!(target(&rig.tick_measured(1, &blocked)[0]).2, 2);
    // ... and step 2's ends the chunk.
    let mut blocked = lagging(2.0);
    blocked[4] -= 0.6;
    assert_eq!(rig.tick_measured(2, &blocked), vec![McuMessage::NeedChunk { seq: 1 }]);

    // The next chunk starts a new baseline; joints that are not 14 finite
    // values are counted and the chunk runs on to its cap.
    let sent = rig.chunk(1, &[], &a);
    assert_eq!(target(&sent[1]).2, 3);
    let mut nan = lagging(0.0);
    nan[0] = f32::NAN;
    assert_eq!(target(&rig.tick_measured(3, &nan)[0]).2, 4);
    assert_eq!(target(&rig.send(HostMessage::Tick { step: 4, joints: &[1, 2, 3] })[0]).2, 5);
    for step in 5..10u32 {
        assert_eq!(target(&rig.tick(step)[0]).2, step + 1);
    }
    assert_eq!(rig.tick(10), vec![McuMessage::NeedChunk { seq: 2 }], "8 targets, the cap");
    assert_eq!(rig.exec.counters.bad_joints, 2);
}

/// Without an image, `ensembled_fallback` runs ensembled targets: the
/// second chunk's first target averages both chunks, as the host's buffer does.
#[test]
fn a_configured_fallback_executes_ensembled() {
    static EMPTY: [u8; 64] = [0; 64];
    let mut rig = Rig::boot(&EMPTY);
    let config = ExecutorConfig { max_k: 2, ensembled_fallback: true, ..ExecutorConfig::default() };
    assert_eq!(rig.send(HostMessage::Configure(config))[0], McuMessage::Configured { config, error: 0 });
    let a = actions(FALLBACK_CHUNK);
    rig.chunk_ep(0, true, &[], &a);
    assert_eq!(target(&rig.tick(0)[0]).3, 1.0);
    assert_eq!(rig.tick(1), vec![McuMessage::NeedChunk { seq: 1 }]);
    let sent = rig.chunk(1, &[], &a);
    let mut host = Ensemble::<ENSEMBLE_SLOTS, MAX_CHUNK, ENSEMBLE_ROWS>::new();
    for start in [0u32, 2] {
        let slot = host.begin(start, FALLBACK_CHUNK).unwrap();
        for (i, row) in slot.iter_mut().enumerate() {
            *row = [i as f32; ACTION_DIM];
        }
    }
    let expected = host.target(2, &Weights::new(ACT_DECAY).unwrap()).unwrap();
    assert_eq!(target(&sent[1]).3.to_bits(), expected[0].to_bits());
    assert_ne!(expected[0], 0.0, "the average differs from the newest chunk's own action 0");
}

/// Without an image the buffer keeps every chunk that covers a step while
/// chunks are at least 10 steps apart (the stale-plan trigger's shortest
/// cut): cut at 10 steps, 10 chunks cover the later steps, and every target
/// equals a buffer that never drops a chunk, bit for bit. An image's smaller
/// buffer would have dropped some.
#[test]
fn the_fallback_buffer_keeps_every_chunk_ten_steps_apart() {
    static EMPTY: [u8; 64] = [0; 64];
    const CUT: usize = 10;
    let mut rig = Rig::boot(&EMPTY);
    let config = ExecutorConfig { max_k: CUT as u16, ensembled_fallback: true, ..ExecutorConfig::default() };
    assert_eq!(rig.send(HostMessage::Configure(config))[0], McuMessage::Configured { config, error: 0 });
    let mut exact = Box::new(Ensemble::<MAX_CHUNK, MAX_CHUNK, { MAX_CHUNK * MAX_CHUNK }>::new());
    let weights = Weights::<MAX_CHUNK>::new(ACT_DECAY).unwrap();
    let mut rng = Rng(7);
    let mut most_covering = 0;
    for seq in 0..2 * ENSEMBLE_SLOTS as u32 {
        let rows = random_rows(&mut rng, FALLBACK_CHUNK);
        let start = seq * CUT as u32;
        exact.begin(start, FALLBACK_CHUNK).unwrap().copy_from_slice(&rows);
        let reply = rig.chunk_ep(seq, seq == 0, &[], &bytes_of(&rows));
        let mut got = vec![target_q(&reply[1])];
        for _ in 1..CUT {
            got.push(target_q(&rig.tick(got.last().unwrap().0)[0]));
        }
        for (s, q) in &got {
            most_covering = most_covering.max(exact.covering(*s));
            assert_eq!(bits(q), bits(&exact.target(*s, &weights).unwrap()), "chunk {seq}, step {s}");
        }
        assert_eq!(rig.tick(start + CUT as u32 - 1), [McuMessage::NeedChunk { seq: seq + 1 }]);
    }
    assert_eq!(most_covering, ENSEMBLE_SLOTS, "the script never filled the buffer");
    assert!(ENSEMBLE_SLOTS > SELECTOR_SLOTS);
}

/// Under latency d the executor asks d steps before the chosen actions run
/// out and streams on while the chunk travels: the episode's first chunk
/// comes after the robot held for d steps (the clock counts them), the
/// next is aligned to the step it was asked at, so its first d actions are
/// past, and its first target goes to the Tick after its arrival.
#[test]
fn under_latency_the_executor_asks_ahead_and_streams_on_while_the_chunk_travels() {
    static EMPTY: [u8; 64] = [0; 64];
    let mut rig = Rig::boot(&EMPTY); // fallback: K = 100
    let config = ExecutorConfig { max_k: 8, latency_steps: 3, ..ExecutorConfig::default() };
    assert_eq!(rig.send(HostMessage::Configure(config)), vec![McuMessage::Configured { config, error: 0 }]);
    let a = actions(FALLBACK_CHUNK);
    let sent = rig.chunk_ep(0, true, &[], &a);
    assert!(matches!(sent[0], McuMessage::Decision { k: 8, .. }), "{:?}", sent[0]);
    assert_eq!(target(&sent[1]), (0, 3, 3, 3.0), "steps 0..3 were held: action 3 is step 3's");
    for step in 3..7u32 {
        assert_eq!(rig.tick(step), vec![target_msg(0, step + 1)], "step {step}");
    }
    // 8 actions from the arrival: 5 chosen, then 3 in flight from the same chunk.
    let sent = rig.tick(7);
    assert_eq!(sent[0], McuMessage::NeedChunk { seq: 1 });
    assert_eq!(target(&sent[1]), (0, 8, 8, 8.0));
    assert_eq!(target(&rig.tick(8)[0]), (0, 9, 9, 9.0));
    assert_eq!(target(&rig.tick(9)[0]), (0, 10, 10, 10.0));
    // Chunk 1, asked at step 8, arrives after step 10: its actions 0..3 are past.
    let sent = rig.chunk(1, &[], &a);
    assert!(matches!(sent[..], [McuMessage::Decision { seq: 1, k: 8, .. }]), "{sent:?}");
    assert_eq!(target(&rig.tick(10)[0]), (1, 3, 11, 3.0));
    assert_eq!(rig.exec.counters.starved, 0);

    let too_long = ExecutorConfig { latency_steps: MAX_CHUNK as u16, ..config };
    assert_eq!(
        rig.send(HostMessage::Configure(too_long)),
        vec![McuMessage::Configured { config, error: Error::LatencyTooLong { steps: 0, max: 0 }.code() }]
    );
}

/// The Target message the fallback chunk `seq` (action i = i) gives for `step`
/// when its first action was step `step - i`'s: here chunk 0 from step 0.
fn target_msg(seq: u32, step: u32) -> McuMessage {
    McuMessage::Target { seq, index: step as u16, step, q: [step as f32; ACTION_DIM] }
}

/// Under latency, a chunk that runs out before the next arrives is held
/// (Starved, counted), and a k' no longer than d asks at once, in the
/// Decision's reply for an episode's first chunk.
#[test]
fn under_latency_a_short_chunk_starves_and_a_late_choice_asks_at_once() {
    let config = |d: u16| ExecutorConfig { latency_steps: d, ..ExecutorConfig::default() };
    // k' = 5 = K, d = 2: 3 chosen actions, then the chunk has none left.
    let mut rig = Rig::boot(image(2, K));
    rig.send(HostMessage::Configure(config(2)));
    let sent = rig.chunk_ep(0, true, &features(&[0.0; D]), &actions(5));
    assert_eq!(target(&sent[1]), (0, 2, 2, 2.0));
    assert_eq!(target(&rig.tick(2)[0]), (0, 3, 3, 3.0));
    assert_eq!(target(&rig.tick(3)[0]), (0, 4, 4, 4.0));
    let sent = rig.tick(4);
    assert_eq!(sent[0], McuMessage::NeedChunk { seq: 1 });
    assert!(matches!(sent[1], McuMessage::Starved { seq: 0, step: 5, q, .. } if q[0] == 4.0), "{sent:?}");
    assert!(matches!(rig.tick(5)[..], [McuMessage::Starved { step: 6, .. }]));
    assert_eq!(rig.exec.counters.starved, 2);
    rig.chunk(1, &features(&[0.0; D]), &actions(5));
    assert_eq!(target(&rig.tick(6)[0]), (1, 2, 7, 2.0));

    // k' = 1 < d = 2: the first chunk's reply already asks for the next.
    let mut rig = Rig::boot(image(0, K));
    rig.send(HostMessage::Configure(config(2)));
    let sent = rig.chunk_ep(0, true, &features(&[0.0; D]), &actions(5));
    assert!(matches!(sent[0], McuMessage::Decision { k: 1, .. }), "{sent:?}");
    assert_eq!(sent[1], McuMessage::NeedChunk { seq: 1 });
    assert_eq!(target(&sent[2]), (0, 2, 2, 2.0));
}

/// Under latency the trigger reads only the chunk's own steps: the Tick
/// right after its arrival reports an in-flight step, whose tracking error
/// (here large) must not become the baseline.
#[test]
fn under_latency_the_trigger_skips_the_step_before_the_arrival() {
    static EMPTY: [u8; 64] = [0; 64];
    let mut rig = Rig::boot(&EMPTY);
    let config = ExecutorConfig {
        max_k: 20,
        stale_threshold: Some(0.5),
        stale_min_steps: 1,
        latency_steps: 2,
        ..ExecutorConfig::default()
    };
    rig.send(HostMessage::Configure(config));
    let a = actions(FALLBACK_CHUNK);
    let lagging = |t: f32, lag: f32| [t - lag; ACTION_DIM];
    rig.chunk_ep(0, true, &[], &a);
    for step in 2..19u32 {
        assert!(matches!(rig.tick_measured(step, &lagging(step as f32, 0.1))[0], McuMessage::Target { .. }));
    }
    assert_eq!(rig.tick_measured(19, &lagging(19.0, 0.1))[0], McuMessage::NeedChunk { seq: 1 }, "at k' - d");
    rig.tick_measured(20, &lagging(20.0, 0.1));
    rig.chunk(1, &[], &a);
    // The in-flight step lagged by 2.0; the chunk's own steps by 0.1 again.
    assert_eq!(target(&rig.tick_measured(21, &lagging(21.0, 2.0))[0]).0, 1);
    for step in 22..30u32 {
        let sent = rig.tick_measured(step, &lagging(step as f32, 0.1));
        assert!(matches!(sent[..], [McuMessage::Target { seq: 1, .. }]), "step {step}: {sent:?}");
    }
}
