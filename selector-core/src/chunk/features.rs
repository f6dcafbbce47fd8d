//! Chunk-aware selector inputs: what the predicted chunk says about each
//! candidate cut, computed from the chunk the MCU already holds (DEHP reads
//! the chunk; PACE cuts at predicted low-speed points).
//!
//! For each candidate k' (header order), three values, in joint units (the
//! image's normalisation scales them):
//! 1. the predicted joint speed at the cut: `|a[i] - a[i-1]|_1` with
//!    `i = min(k', K - 1)`, the first action not executed;
//! 2. the predicted gripper change near the cut: the summed |change| of the
//!    two gripper targets over `[k'-1-W, k'-1+W]` (W = [`GRIPPER_WINDOW`]),
//!    clamped to the chunk;
//! 3. the distance from the chunk's start: `|a[k'-1] - a[0]|_1`.

use super::{joints, l1, Row, Rows};
use crate::error::Error;

/// Values per candidate.
pub const PER_CANDIDATE: usize = 3;

/// The gripper targets in ALOHA's 14-dim action (left arm 0..=6, right 7..=13).
pub const GRIPPER_JOINTS: [usize; 2] = [6, 13];

/// Half-width, in steps, of the gripper-change window around a cut.
pub const GRIPPER_WINDOW: usize = 5;

/// The predicted joint speed `|a[i] - a[i-1]|_1` (needs 1 <= i < len).
pub fn speed(chunk: &[Row], i: usize) -> f32 {
    speed_of(chunk, i)
}

fn speed_of<R: Rows + ?Sized>(chunk: &R, i: usize) -> f32 {
    l1(&(joints(&chunk.row(i)) - joints(&chunk.row(i - 1))))
}

/// The summed |change| of the gripper targets between rows `lo` and `hi`.
pub fn gripper_change(chunk: &[Row], lo: usize, hi: usize) -> f32 {
    gripper_change_of(chunk, lo, hi)
}

fn gripper_change_of<R: Rows + ?Sized>(chunk: &R, lo: usize, hi: usize) -> f32 {
    let (lo, hi) = (chunk.row(lo), chunk.row(hi));
    let mut sum = 0.0f32;
    for g in GRIPPER_JOINTS {
        sum = sum + (hi[g] - lo[g]).abs();
    }
    sum
}

/// Writes the [`PER_CANDIDATE`] values of every candidate into `out`,
/// candidate after candidate.
///
/// # Errors
/// [`Error::ChunkLength`] for a chunk of fewer than 2 actions,
/// [`Error::CandidateOutOfRange`] for a candidate of 0 or above the chunk's
/// length, [`Error::InputLength`] when `out` does not hold exactly
/// `3 * candidates.len()` values.
pub fn compute(chunk: &[Row], candidates: &[u16], out: &mut [f32]) -> Result<(), Error> {
    compute_rows(chunk, candidates, out)
}

/// [`compute`] over any [`Rows`]: the same arithmetic in the same order, so
/// a chunk still in its wire bytes ([`super::LeRows`]) gives the same bits.
///
/// # Errors
/// As [`compute`].
pub fn compute_rows<R: Rows + ?Sized>(chunk: &R, candidates: &[u16], out: &mut [f32]) -> Result<(), Error> {
    let k_max = chunk.count();
    if k_max < 2 || k_max > u16::MAX as usize {
        return Err(Error::ChunkLength { len: k_max, min: 2, max: u16::MAX as usize });
    }
    if out.len() != PER_CANDIDATE * candidates.len() {
        return Err(Error::InputLength { expected: PER_CANDIDATE * candidates.len(), found: out.len() });
    }
    for (&k, values) in candidates.iter().zip(out.chunks_exact_mut(PER_CANDIDATE)) {
        let k = k as usize;
        if k == 0 || k > k_max {
            return Err(Error::CandidateOutOfRange { candidate: k as u16, chunk_len: k_max as u16 });
        }
        let last = k - 1;
        let cut = k.min(k_max - 1);
        let lo = last.saturating_sub(GRIPPER_WINDOW);
        let hi = (last + GRIPPER_WINDOW).min(k_max - 1);
        values[0] = speed_of(chunk, cut);
        values[1] = gripper_change_of(chunk, lo, hi);
        values[2] = l1(&(joints(&chunk.row(last)) - joints(&chunk.row(0))));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_follow_their_definitions() {
        // Joint j moves by (j + 1) * 0.1 per step; the grippers jump at step 50.
        let mut chunk = [[0.0f32; 14]; 100];
        for (t, row) in chunk.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = t as f32 * (j + 1) as f32 * 0.1;
            }
            for g in GRIPPER_JOINTS {
                row[g] = if t >= 50 { 1.0 } else { 0.0 };
            }
        }
        let mut out = [0.0f32; 9];
        compute(&chunk, &[1, 50, 100], &mut out).unwrap();
        let arm_speed: f32 = (0..14).filter(|j| !GRIPPER_JOINTS.contains(j)).map(|j| (j + 1) as f32 * 0.1).sum();
        assert!((out[0] - arm_speed).abs() < 1e-4, "{out:?}");
        assert_eq!(out[1], 0.0); // steps 0..=5: no gripper change
        assert_eq!(out[2], 0.0); // k' = 1: the cut is the start
        assert!((out[3] - (arm_speed + 2.0)).abs() < 1e-4); // row 50 - row 49 includes the jump
        assert_eq!(out[4], 2.0); // window 44..=54 holds the jump
        assert!((out[6] - arm_speed).abs() < 1e-4); // k' = K: the last step's speed
        assert_eq!(out[7], 0.0);
        assert!((out[8] - (arm_speed * 99.0 + 2.0)).abs() < 1e-2);
    }

    #[test]
    fn wire_bytes_give_the_same_bits_as_rows() {
        let mut chunk = [[0.0f32; 14]; 30];
        let mut x = 0.37f32;
        for row in chunk.iter_mut() {
            for v in row.iter_mut() {
                x = (x * 3.7 + 0.11) % 2.0 - 1.0;
                *v = x;
            }
        }
        let bytes: [u8; 30 * 56] = core::array::from_fn(|i| chunk[i / 56][i % 56 / 4].to_le_bytes()[i % 4]);
        let rows = super::super::LeRows::new(&bytes).unwrap();
        let (mut a, mut b) = ([0.0f32; 12], [0.0f32; 12]);
        compute(&chunk, &[1, 7, 29, 30], &mut a).unwrap();
        compute_rows(&rows, &[1, 7, 29, 30], &mut b).unwrap();
        assert_eq!(a.map(f32::to_bits), b.map(f32::to_bits));
        assert!(super::super::LeRows::new(&bytes[..55]).is_err());
    }

    #[test]
    fn bad_arguments_are_errors() {
        let chunk = [[0.0f32; 14]; 10];
        let mut out = [0.0f32; 3];
        assert_eq!(compute(&chunk[..1], &[1], &mut out), Err(Error::ChunkLength { len: 1, min: 2, max: 65535 }));
        assert_eq!(compute(&chunk, &[11], &mut out), Err(Error::CandidateOutOfRange { candidate: 11, chunk_len: 10 }));
        assert_eq!(compute(&chunk, &[0], &mut out), Err(Error::CandidateOutOfRange { candidate: 0, chunk_len: 10 }));
        assert_eq!(compute(&chunk, &[1, 2], &mut out), Err(Error::InputLength { expected: 6, found: 3 }));
    }
}
