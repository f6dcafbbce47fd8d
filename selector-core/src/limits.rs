//! Every size limit shared by the core, the firmware and the host harness, in
//! one place: the network's shape limits, the paper's sizes, and the
//! firmware's buffers and clock. Each is written once; the firmware, `hil`
//! and the tests import them from here instead of repeating the numbers.

/// Most chunk-length candidates an image may hold (the size of the header's list).
pub const MAX_CANDIDATES: usize = 16;

/// Linear layers in the selector: three hidden blocks and the categorical head.
pub const NUM_LAYERS: usize = 4;

/// Hidden (Linear -> ReLU) blocks before the head.
pub const NUM_HIDDEN_LAYERS: usize = 3;

/// The paper's input size: 3 x d_model with d_model = 512.
pub const PAPER_INPUT_DIM: usize = 1536;

/// The paper's hidden width.
pub const PAPER_HIDDEN_DIM: usize = 512;

/// The paper's candidate chunk lengths.
pub const PAPER_CANDIDATES: [u16; 6] = [1, 30, 50, 70, 90, 100];

/// ACT's chunk length in the paper.
pub const PAPER_CHUNK_LEN: u16 = 100;

/// Largest D the firmware's scratch holds: the paper's encoder features
/// plus the chunk features of up to [`MAX_CANDIDATES`] candidates.
pub const FIRMWARE_MAX_INPUT: usize = PAPER_INPUT_DIM + crate::chunk::features::PER_CANDIDATE * MAX_CANDIDATES;

/// The closest chunks the firmware's buffer keeps every covering row of:
/// the stale-plan trigger's shortest cut, in steps.
pub const FIRMWARE_EXACT_SPACING: usize = 10;

/// Chunks the firmware buffers for ensembled execution (the newest and the
/// remainders of earlier ones): with K = 100, chunks at least
/// [`FIRMWARE_EXACT_SPACING`] steps apart are never dropped, so the
/// firmware's targets are temporal ensembling's exactly.
pub const FIRMWARE_ENSEMBLE_SLOTS: usize = FIRMWARE_MAX_CHUNK.div_ceil(FIRMWARE_EXACT_SPACING);

/// Rows of the firmware's chunk pool: the rows still to come of chunks
/// [`FIRMWARE_EXACT_SPACING`] apart (100 + 90 + ... + 10 = 550, 30.8 KB).
pub const FIRMWARE_ENSEMBLE_ROWS: usize = crate::chunk::ensemble::rows_for(FIRMWARE_MAX_CHUNK, FIRMWARE_EXACT_SPACING);

/// Chunks an ensembled selector image's targets average over, here and on
/// the firmware: the buffer every shipped ensembled selector was trained and
/// evaluated with (with K = 100 and k' >= 25 nothing is dropped; a shorter
/// k' drops the oldest chunk).
pub const SELECTOR_ENSEMBLE_SLOTS: usize = 4;

/// Rows a pool needs to hold a selector's chunks whole, so that only their
/// count limits them.
pub const SELECTOR_ENSEMBLE_ROWS: usize = SELECTOR_ENSEMBLE_SLOTS * FIRMWARE_MAX_CHUNK;

/// Largest H the firmware's scratch holds (the paper's).
pub const FIRMWARE_MAX_HIDDEN: usize = PAPER_HIDDEN_DIM;

/// Largest K the firmware buffers.
pub const FIRMWARE_MAX_CHUNK: usize = PAPER_CHUNK_LEN as usize;

/// The firmware's link receive buffer: a paper-size Chunk (1536 features +
/// 100 x 14 actions) is about 11.8 KB framed.
pub const FIRMWARE_RX_BYTES: usize = 16 * 1024;

/// The firmware's transmit scratch: the largest MCU message is a Decision or
/// a Report.
pub const FIRMWARE_TX_BYTES: usize = 512;

/// The firmware's transmit frame buffer: the scratch after COBS (one byte
/// per 254, rounded up generously) and the delimiter.
pub const FIRMWARE_TX_FRAME_BYTES: usize = FIRMWARE_TX_BYTES + FIRMWARE_TX_BYTES / 128 + 4;

/// Instructions per SysTick tick: the core clock runs at 25 MHz and QEMU's
/// `-icount shift=0` makes one instruction take 1 ns.
pub const INSTRUCTIONS_PER_TICK: u32 = 40;
