//! Host unit tests of the executor, with a fake board and a recording link:
//! boot, chunk sequencing, NeedChunk/Tick ordering, retransmissions,
//! fallback, rejected chunks, Late and Starved, and frame counting.

use std::boxed::Box;
use std::cell::Cell;
use std::vec;
use std::vec::Vec;

use selector_core::encode::{encode_f32, AlignedImage, DenseParams, SelectorParams};
use selector_core::link::{encode_frame, ChunkPart, HostMessage, McuMessage, Mode, ACTION_DIM};
use selector_core::Error;

use super::{Board, Executor, Link, FALLBACK_CHUNK, MAX_CHUNK};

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
        self.send(HostMessage::Chunk { seq, features: f, actions: a })
    }
    fn tick(&mut self, step: u32) -> Vec<McuMessage> {
        self.send(HostMessage::Tick { step })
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
            let want = Error::DimensionOutOfRange { dim: selector_core::error::Dim::ChunkLen, value: 0, max: 0 };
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
