//! Ensembled chunk execution: the target for a step is ACT's temporal
//! ensembling average over every buffered chunk that covers the step,
//! `sum_i w_i a_i / sum_i w_i` with `w_i = exp(-m i)` and i = 0 the oldest
//! chunk (ACT's weighting, m = 0.01).
//!
//! Temporal ensembling proper queries ACT at every step. Here ACT is queried
//! only at a decision, and the unexecuted remainders of earlier chunks are
//! kept, so the next k' targets get the smoothing of several predictions at
//! the selector's query count. The buffer holds at most `SLOTS` chunks, or a
//! smaller capacity set at run time; when a new chunk arrives with the buffer
//! full, the oldest is dropped. With K = 100, chunks at least 100 / n steps
//! apart are never dropped from n slots: 4 for k' >= 25, 10 for k' >= 10.

use super::{joints, Joints, Row};
use crate::error::Error;
use crate::link::ACTION_DIM;
use crate::math;

/// ACT's ensembling decay m.
pub const ACT_DECAY: f32 = 0.01;

/// The weights `w_i = exp(-m i)`, i = 0 for the oldest covering chunk,
/// computed with [`math::exp`] so that every target computes the same bits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Weights<const SLOTS: usize> {
    w: [f32; SLOTS],
}

impl<const SLOTS: usize> Weights<SLOTS> {
    /// The weights for decay `m`.
    ///
    /// # Errors
    /// [`Error::InvalidEnsembleDecay`] unless `m` is finite and >= 0.
    pub fn new(m: f32) -> Result<Self, Error> {
        if !(m.is_finite() && m >= 0.0) {
            return Err(Error::InvalidEnsembleDecay);
        }
        let mut w = [0.0f32; SLOTS];
        for (i, w) in w.iter_mut().enumerate() {
            *w = math::exp(-(m * i as f32));
        }
        Ok(Weights { w })
    }

    /// The weight of the i-th covering chunk (0 = oldest).
    pub fn get(&self, i: usize) -> f32 {
        self.w.get(i).copied().unwrap_or(0.0)
    }
}

/// Rows a pool needs so that chunks of `k` actions starting at least
/// `spacing` steps apart are never dropped for room: the newest chunk whole,
/// plus what the older ones have left (k - spacing, k - 2 spacing, ...).
pub const fn rows_for(k: usize, spacing: usize) -> usize {
    let mut rows = 0;
    let mut left = k;
    while left > 0 {
        rows += left;
        left = left.saturating_sub(if spacing == 0 { 1 } else { spacing });
    }
    rows
}

/// Up to `SLOTS` chunks of at most `K` actions each, oldest first, in a pool
/// of `ROWS` rows. A new chunk discards the rows of every buffered chunk
/// before its first step (no later target reads them), so the pool holds
/// only rows still to come: [`rows_for`] gives the size that never drops a
/// chunk at a given spacing. `const`-constructible so the firmware can keep
/// it in a static.
#[derive(Clone)]
pub struct Ensemble<const SLOTS: usize, const K: usize, const ROWS: usize> {
    /// The buffered chunks' kept rows, oldest chunk first, packed from 0.
    rows: [Row; ROWS],
    /// Per buffered chunk, oldest first: the step of its first action,
    start: [u32; SLOTS],
    /// its length as it arrived,
    len: [u16; SLOTS],
    /// how many of its first rows were discarded,
    skipped: [u16; SLOTS],
    /// and where its first kept row is in `rows`.
    offset: [u16; SLOTS],
    count: usize,
    /// Chunks kept at most (1..=SLOTS).
    capacity: usize,
}

impl<const SLOTS: usize, const K: usize, const ROWS: usize> Ensemble<SLOTS, K, ROWS> {
    /// An empty buffer. `SLOTS` must be 1..=255, K at least 1 and at most
    /// ROWS, ROWS below 65536 (checked at compile time).
    pub const fn new() -> Self {
        const { assert!(SLOTS >= 1 && SLOTS <= 255 && K >= 1 && K <= ROWS && ROWS <= u16::MAX as usize) };
        Ensemble {
            rows: [[0.0; ACTION_DIM]; ROWS],
            start: [0; SLOTS],
            len: [0; SLOTS],
            skipped: [0; SLOTS],
            offset: [0; SLOTS],
            count: 0,
            capacity: SLOTS,
        }
    }

    /// Keeps at most `chunks` chunks from now on (the oldest go first), so a
    /// buffer sized for one use runs another's smaller buffer bit for bit.
    ///
    /// # Errors
    /// [`Error::EnsembleCapacity`] for `chunks` outside 1..=SLOTS; the
    /// buffer is then unchanged.
    pub fn set_capacity(&mut self, chunks: usize) -> Result<(), Error> {
        if chunks == 0 || chunks > SLOTS {
            return Err(Error::EnsembleCapacity { requested: chunks, max: SLOTS });
        }
        self.capacity = chunks;
        while self.count > chunks {
            self.remove(0);
        }
        Ok(())
    }

    /// Chunks kept at most.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Forgets every chunk (a new episode).
    pub fn clear(&mut self) {
        self.count = 0;
    }

    /// Chunks buffered.
    pub fn len(&self) -> usize {
        self.count
    }

    /// True when no chunk is buffered.
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// Makes room for a chunk of `len` actions whose first action is the
    /// target of step `start`, and returns its rows to fill. Rows before
    /// `start` are discarded and chunks that end before it retired; when the
    /// buffer still holds `capacity` chunks, or the pool has no room for
    /// `len` rows, the oldest chunks are dropped.
    ///
    /// # Errors
    /// [`Error::ChunkLength`] for `len` outside 1..=K, and
    /// [`Error::ChunkOutOfOrder`] for a `start` before the newest chunk's.
    /// Either leaves the buffer unchanged.
    pub fn begin(&mut self, start: u32, len: usize) -> Result<&mut [Row], Error> {
        if len == 0 || len > K {
            return Err(Error::ChunkLength { len, min: 1, max: K });
        }
        if let Some((newest, _)) = self.newest() {
            if start < newest {
                return Err(Error::ChunkOutOfOrder { start, newest });
            }
        }
        // Retire the chunks that end before `start`, discard the rows before it.
        let mut pos = 0;
        while pos < self.count {
            if self.covers(pos, start) {
                let skip = (start - self.start[pos]) as u16;
                self.offset[pos] += skip - self.skipped[pos];
                self.skipped[pos] = skip;
                pos += 1;
            } else {
                self.remove(pos);
            }
        }
        while self.count >= self.capacity || self.kept_rows() + len > ROWS {
            self.remove(0);
        }
        // Pack the kept rows from 0 (oldest first, so every move goes down).
        let mut next = 0usize;
        for pos in 0..self.count {
            let (from, n) = (self.offset[pos] as usize, self.kept(pos));
            self.rows.copy_within(from..from + n, next);
            self.offset[pos] = next as u16;
            next += n;
        }
        let pos = self.count;
        self.start[pos] = start;
        self.len[pos] = len as u16;
        self.skipped[pos] = 0;
        self.offset[pos] = next as u16;
        self.count += 1;
        Ok(&mut self.rows[next..next + len])
    }

    /// The newest chunk: its first step and its rows (all of them: a chunk
    /// keeps every row until the next one arrives).
    pub fn newest(&self) -> Option<(u32, &[Row])> {
        let pos = self.count.checked_sub(1)?;
        let from = self.offset[pos] as usize;
        Some((self.start[pos], &self.rows[from..from + self.len[pos] as usize]))
    }

    /// How many buffered chunks cover `step`.
    pub fn covering(&self, step: u32) -> usize {
        (0..self.count).filter(|&pos| self.covers(pos, step)).count()
    }

    /// The ensembled target of `step`: the covering chunks' actions for the
    /// step, oldest first, weighted by `weights` and divided by the weights'
    /// sum. With one covering chunk it is that chunk's action, bit for bit.
    ///
    /// # Errors
    /// [`Error::StepNotCovered`] when no buffered chunk covers `step`.
    pub fn target(&self, step: u32, weights: &Weights<SLOTS>) -> Result<Row, Error> {
        let mut acc = Joints::zeros();
        let mut total = 0.0f32;
        let mut i = 0;
        for pos in 0..self.count {
            if self.covers(pos, step) {
                let w = weights.get(i);
                let index = self.offset[pos] as usize + (step - self.start[pos]) as usize - self.skipped[pos] as usize;
                acc = acc + joints(&self.rows[index]) * w;
                total = total + w;
                i += 1;
            }
        }
        if i == 0 {
            return Err(Error::StepNotCovered { step });
        }
        let q = acc / total;
        let mut out = [0.0f32; ACTION_DIM];
        out.copy_from_slice(q.as_slice());
        Ok(out)
    }

    /// Rows of the chunk at `pos` still kept.
    fn kept(&self, pos: usize) -> usize {
        (self.len[pos] - self.skipped[pos]) as usize
    }

    /// Rows kept over every buffered chunk.
    fn kept_rows(&self) -> usize {
        (0..self.count).map(|pos| self.kept(pos)).sum()
    }

    /// Forgets the chunk at `pos` (its rows are reclaimed by the next packing).
    fn remove(&mut self, pos: usize) {
        let after = pos + 1..self.count;
        self.start.copy_within(after.clone(), pos);
        self.len.copy_within(after.clone(), pos);
        self.skipped.copy_within(after.clone(), pos);
        self.offset.copy_within(after, pos);
        self.count -= 1;
    }

    /// True when the chunk at `pos` still holds the action of `step`.
    fn covers(&self, pos: usize, step: u32) -> bool {
        let first = self.start[pos] + u32::from(self.skipped[pos]);
        step >= first && step - self.start[pos] < u32::from(self.len[pos])
    }
}

impl<const SLOTS: usize, const K: usize, const ROWS: usize> Default for Ensemble<SLOTS, K, ROWS> {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fill(rows: &mut [Row], base: f32) {
        for (t, row) in rows.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = base + t as f32 + 0.01 * j as f32;
            }
        }
    }

    #[test]
    fn one_chunk_is_executed_as_predicted() {
        let mut e = Ensemble::<4, 10, 40>::new();
        fill(e.begin(0, 10).unwrap(), 1.0);
        let w = Weights::new(ACT_DECAY).unwrap();
        for t in 0..10 {
            assert_eq!(e.target(t, &w).unwrap(), e.newest().unwrap().1[t as usize]);
        }
        assert_eq!(e.target(10, &w), Err(Error::StepNotCovered { step: 10 }));
    }

    #[test]
    fn overlapping_chunks_average_oldest_first() {
        let mut e = Ensemble::<4, 10, 40>::new();
        fill(e.begin(0, 10).unwrap(), 0.0);
        fill(e.begin(4, 10).unwrap(), 100.0);
        let w = Weights::<4>::new(0.5).unwrap();
        let (w0, w1) = (w.get(0), w.get(1));
        assert_eq!(w0, 1.0);
        let q = e.target(6, &w).unwrap();
        // Step 6: row 6 of the first chunk (6.0), row 2 of the second (102.0).
        let expect = (6.0f32 * w0 + 102.0 * w1) / (w0 + w1);
        assert_eq!(q[0], (0.0 + 6.0 * w0 + 102.0 * w1) / (w0 + w1));
        assert!((q[0] - expect).abs() < 1e-4);
        assert_eq!(e.covering(6), 2);
        assert_eq!(e.covering(12), 1);
    }

    #[test]
    fn retires_finished_chunks_and_drops_the_oldest_when_full() {
        let mut e = Ensemble::<2, 10, 20>::new();
        fill(e.begin(0, 10).unwrap(), 0.0);
        fill(e.begin(3, 10).unwrap(), 10.0);
        fill(e.begin(6, 10).unwrap(), 20.0); // full: the chunk from 0 goes
        assert_eq!(e.len(), 2);
        assert_eq!(e.covering(7), 2);
        fill(e.begin(13, 10).unwrap(), 30.0); // the chunk from 3 ended at 12
        assert_eq!(e.len(), 2);
        assert_eq!(e.newest().unwrap().0, 13);
        let w = Weights::<2>::new(0.0).unwrap();
        // Step 14: chunk 6 row 8 (28.0) and chunk 13 row 1 (31.0), equal weights.
        assert_eq!(e.target(14, &w).unwrap()[0], (28.0 + 31.0) / 2.0);
    }

    #[test]
    fn a_smaller_capacity_runs_the_smaller_buffer_bit_for_bit() {
        let (mut big, mut small) = (Ensemble::<6, 10, 60>::new(), Ensemble::<2, 10, 20>::new());
        big.set_capacity(2).unwrap();
        assert_eq!(big.capacity(), 2);
        let w6 = Weights::<6>::new(0.3).unwrap();
        let w2 = Weights::<2>::new(0.3).unwrap();
        for (i, start) in [0u32, 2, 4, 6, 8].into_iter().enumerate() {
            fill(big.begin(start, 10).unwrap(), 10.0 * i as f32);
            fill(small.begin(start, 10).unwrap(), 10.0 * i as f32);
            assert_eq!(big.len(), small.len());
            for step in start..start + 10 {
                assert_eq!(
                    big.target(step, &w6).unwrap().map(f32::to_bits),
                    small.target(step, &w2).unwrap().map(f32::to_bits)
                );
            }
        }
        // Raising it keeps what is there; lowering it drops the oldest.
        big.set_capacity(6).unwrap();
        fill(big.begin(9, 10).unwrap(), 90.0);
        assert_eq!(big.covering(9), 3);
        big.set_capacity(1).unwrap();
        assert_eq!((big.len(), big.newest().unwrap().0), (1, 9));
        assert_eq!(big.set_capacity(0), Err(Error::EnsembleCapacity { requested: 0, max: 6 }));
        assert_eq!(big.set_capacity(7), Err(Error::EnsembleCapacity { requested: 7, max: 6 }));
        assert_eq!(big.capacity(), 1);
    }

    #[test]
    fn a_pool_of_rows_for_a_spacing_never_drops_a_chunk_at_that_spacing() {
        assert_eq!(rows_for(100, 10), 550);
        assert_eq!(rows_for(10, 3), 10 + 7 + 4 + 1);
        assert_eq!(rows_for(4, 0), 10);
        const POOL: usize = rows_for(10, 3);
        // Every chunk kept whole in `exact`; `pooled` holds only the rows still to come.
        let (mut exact, mut pooled) = (Ensemble::<10, 10, 100>::new(), Ensemble::<10, 10, POOL>::new());
        let w = Weights::<10>::new(0.2).unwrap();
        for (i, start) in [0u32, 3, 6, 9, 12, 15, 19, 22].into_iter().enumerate() {
            fill(exact.begin(start, 10).unwrap(), 10.0 * i as f32);
            fill(pooled.begin(start, 10).unwrap(), 10.0 * i as f32);
            assert_eq!(exact.len(), pooled.len(), "chunk {i}: nothing dropped");
            for step in start..start + 10 {
                assert_eq!(
                    exact.target(step, &w).unwrap().map(f32::to_bits),
                    pooled.target(step, &w).unwrap().map(f32::to_bits)
                );
            }
        }
        // Closer chunks run the pool out of room: the oldest goes.
        let mut small = Ensemble::<10, 10, 15>::new();
        fill(small.begin(0, 10).unwrap(), 0.0);
        fill(small.begin(1, 10).unwrap(), 10.0); // 9 + 10 rows > 15
        assert_eq!((small.len(), small.covering(5)), (1, 1));
        assert_eq!(small.target(5, &w).unwrap()[0], 14.0);
        // A discarded row is no longer covered, the newest chunk keeps all of its own.
        assert_eq!(pooled.covering(0), 0);
        assert_eq!(pooled.newest().unwrap().1.len(), 10);
    }

    #[test]
    fn bad_chunks_leave_the_buffer_unchanged() {
        let mut e = Ensemble::<2, 10, 20>::new();
        fill(e.begin(5, 10).unwrap(), 0.0);
        assert_eq!(e.begin(4, 10).err(), Some(Error::ChunkOutOfOrder { start: 4, newest: 5 }));
        assert_eq!(e.begin(6, 0).err(), Some(Error::ChunkLength { len: 0, min: 1, max: 10 }));
        assert_eq!(e.begin(6, 11).err(), Some(Error::ChunkLength { len: 11, min: 1, max: 10 }));
        assert_eq!(e.len(), 1);
        assert_eq!(Weights::<2>::new(f32::NAN), Err(Error::InvalidEnsembleDecay));
        assert_eq!(Weights::<2>::new(-0.1), Err(Error::InvalidEnsembleDecay));
    }
}
