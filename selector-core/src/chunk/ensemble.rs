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

/// Up to `SLOTS` chunks of at most `K` actions each, oldest first.
/// `const`-constructible so the firmware can keep it in a static.
#[derive(Clone)]
pub struct Ensemble<const SLOTS: usize, const K: usize> {
    rows: [[Row; K]; SLOTS],
    start: [u32; SLOTS],
    len: [u16; SLOTS],
    /// Physical slot of each buffered chunk, oldest first.
    order: [u8; SLOTS],
    count: usize,
    /// Chunks kept at most (1..=SLOTS).
    capacity: usize,
}

impl<const SLOTS: usize, const K: usize> Ensemble<SLOTS, K> {
    /// An empty buffer. `SLOTS` must be 1..=255 (checked at compile time).
    pub const fn new() -> Self {
        const { assert!(SLOTS >= 1 && SLOTS <= 255 && K >= 1 && K <= u16::MAX as usize) };
        Ensemble {
            rows: [[[0.0; ACTION_DIM]; K]; SLOTS],
            start: [0; SLOTS],
            len: [0; SLOTS],
            order: [0; SLOTS],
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
        self.drop_oldest_beyond(chunks);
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
    /// target of step `start`, and returns its rows to fill. Chunks that end
    /// before `start` are retired; when the buffer is still full, the oldest
    /// chunk is dropped.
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
        // Keep, in order, the chunks that still cover `start`.
        let mut kept = 0;
        for pos in 0..self.count {
            let slot = self.order[pos] as usize;
            if self.covers(slot, start) {
                self.order[kept] = slot as u8;
                kept += 1;
            }
        }
        self.count = kept;
        self.drop_oldest_beyond(self.capacity - 1);
        // A physical slot no buffered chunk uses (one exists: count < capacity <= SLOTS).
        let free = (0..SLOTS).find(|s| !self.order[..self.count].contains(&(*s as u8))).unwrap_or(0);
        self.order[self.count] = free as u8;
        self.count += 1;
        self.start[free] = start;
        self.len[free] = len as u16;
        Ok(&mut self.rows[free][..len])
    }

    /// The newest chunk: its first step and its rows.
    pub fn newest(&self) -> Option<(u32, &[Row])> {
        let slot = *self.order[..self.count].last()? as usize;
        Some((self.start[slot], &self.rows[slot][..self.len[slot] as usize]))
    }

    /// How many buffered chunks cover `step`.
    pub fn covering(&self, step: u32) -> usize {
        self.order[..self.count].iter().filter(|&&s| self.covers(s as usize, step)).count()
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
        for &slot in &self.order[..self.count] {
            let slot = slot as usize;
            if self.covers(slot, step) {
                let w = weights.get(i);
                let row = &self.rows[slot][(step - self.start[slot]) as usize];
                acc = acc + joints(row) * w;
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

    /// Drops the oldest chunks until at most `keep` are buffered.
    fn drop_oldest_beyond(&mut self, keep: usize) {
        if self.count > keep {
            let drop = self.count - keep;
            self.order.copy_within(drop..self.count, 0);
            self.count = keep;
        }
    }

    fn covers(&self, slot: usize, step: u32) -> bool {
        step >= self.start[slot] && ((step - self.start[slot]) as usize) < self.len[slot] as usize
    }
}

impl<const SLOTS: usize, const K: usize> Default for Ensemble<SLOTS, K> {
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
        let mut e = Ensemble::<4, 10>::new();
        fill(e.begin(0, 10).unwrap(), 1.0);
        let w = Weights::new(ACT_DECAY).unwrap();
        for t in 0..10 {
            assert_eq!(e.target(t, &w).unwrap(), e.newest().unwrap().1[t as usize]);
        }
        assert_eq!(e.target(10, &w), Err(Error::StepNotCovered { step: 10 }));
    }

    #[test]
    fn overlapping_chunks_average_oldest_first() {
        let mut e = Ensemble::<4, 10>::new();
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
        let mut e = Ensemble::<2, 10>::new();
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
        let (mut big, mut small) = (Ensemble::<6, 10>::new(), Ensemble::<2, 10>::new());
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
    fn bad_chunks_leave_the_buffer_unchanged() {
        let mut e = Ensemble::<2, 10>::new();
        fill(e.begin(5, 10).unwrap(), 0.0);
        assert_eq!(e.begin(4, 10).err(), Some(Error::ChunkOutOfOrder { start: 4, newest: 5 }));
        assert_eq!(e.begin(6, 0).err(), Some(Error::ChunkLength { len: 0, min: 1, max: 10 }));
        assert_eq!(e.begin(6, 11).err(), Some(Error::ChunkLength { len: 11, min: 1, max: 10 }));
        assert_eq!(e.len(), 1);
        assert_eq!(Weights::<2>::new(f32::NAN), Err(Error::InvalidEnsembleDecay));
        assert_eq!(Weights::<2>::new(-0.1), Err(Error::InvalidEnsembleDecay));
    }
}
