//! How a chunk's actions become the executed targets, on the host exactly as
//! on the firmware: plain (the newest chunk's rows, as predicted) or
//! ensembled (selector-core's [`Ensemble`] over the buffered chunks, ACT's
//! temporal-ensembling weights). Training rollouts and evaluation both run
//! chunks through a [`ChunkStream`], so a selector trained in a mode is
//! evaluated, and runs on the MCU, in the same mode.

use anyhow::{ensure, Result};
use selector_core::chunk::ensemble::{rows_for, Ensemble, Weights, ACT_DECAY};
use selector_core::chunk::Row;
use selector_core::limits::{
    FIRMWARE_ENSEMBLE_ROWS, FIRMWARE_ENSEMBLE_SLOTS, FIRMWARE_MAX_CHUNK, SELECTOR_ENSEMBLE_SLOTS,
};
use selector_core::Execution;
use serde::{Deserialize, Serialize};

/// The execution mode, as the command line and the training config spell it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum ExecutionMode {
    /// The first k' actions of the newest chunk.
    #[default]
    Plain,
    /// Each target averages every buffered chunk covering the step.
    Ensembled,
}

impl ExecutionMode {
    /// selector-core's value.
    pub fn core(self) -> Execution {
        match self {
            ExecutionMode::Plain => Execution::Plain,
            ExecutionMode::Ensembled => Execution::Ensembled,
        }
    }
}

/// Chunks buffered by [`ChunkStream::exact`]: every chunk that can cover a
/// step (k' >= 1), so ensembling there is exactly ACT's.
pub const EXACT_SLOTS: usize = FIRMWARE_MAX_CHUNK;
/// Its pool: every row still to come of chunks one step apart.
const EXACT_ROWS: usize = rows_for(FIRMWARE_MAX_CHUNK, 1);

/// The firmware's chunk pool: [`FIRMWARE_ENSEMBLE_SLOTS`] chunks in
/// [`FIRMWARE_ENSEMBLE_ROWS`] rows, run at the capacity the firmware sets.
type FirmwarePool = Ensemble<FIRMWARE_ENSEMBLE_SLOTS, FIRMWARE_MAX_CHUNK, FIRMWARE_ENSEMBLE_ROWS>;

/// The chunk buffer: the firmware's, or one that never drops a chunk.
#[derive(Clone)]
enum Buffer {
    Selector(Box<FirmwarePool>, Weights<FIRMWARE_ENSEMBLE_SLOTS>),
    Exact(Box<Ensemble<EXACT_SLOTS, FIRMWARE_MAX_CHUNK, EXACT_ROWS>>, Weights<EXACT_SLOTS>),
}

/// The chunks of one episode and the targets they give.
#[derive(Clone)]
pub struct ChunkStream {
    execution: Execution,
    buffer: Buffer,
}

impl ChunkStream {
    /// The buffer a selector image runs over ([`SELECTOR_ENSEMBLE_SLOTS`]
    /// chunks), in training, in evaluation and on the MCU, so that the host
    /// and the MCU agree bit for bit.
    pub fn selector(execution: Execution) -> Self {
        Self::firmware(execution, SELECTOR_ENSEMBLE_SLOTS)
    }

    /// The buffer of a selector image whose chunks the stale-plan trigger
    /// may end early: all [`FIRMWARE_ENSEMBLE_SLOTS`] chunks, as the
    /// firmware holds them once the trigger is configured. It equals
    /// [`ChunkStream::exact`] while chunks start at least 10 steps apart.
    pub fn selector_with_trigger(execution: Execution) -> Self {
        Self::firmware(execution, FIRMWARE_ENSEMBLE_SLOTS)
    }

    /// The firmware's pool holding at most `chunks` chunks.
    fn firmware(execution: Execution, chunks: usize) -> Self {
        let weights = Weights::new(ACT_DECAY).expect("ACT's decay is valid");
        let mut pool = Box::new(FirmwarePool::new());
        pool.set_capacity(chunks).expect("the capacity is within the pool's slots");
        ChunkStream { execution, buffer: Buffer::Selector(pool, weights) }
    }

    /// A buffer that keeps every covering chunk, with ensembling decay `m`
    /// (ACT's is [`ACT_DECAY`]): for the rules, such as `fixed_k10_te`, the
    /// stale-plan trigger and temporal ensembling (`fixed_k1` over this
    /// buffer). The firmware's fallback buffer equals it while chunks start
    /// at least 10 steps apart (`FIRMWARE_ENSEMBLE_SLOTS`).
    ///
    /// # Errors
    /// `m` is not finite and >= 0.
    pub fn exact(execution: Execution, m: f32) -> Result<Self> {
        let weights = Weights::new(m).map_err(|e| anyhow::anyhow!("ensembling decay m = {m}: {e}"))?;
        Ok(ChunkStream { execution, buffer: Buffer::Exact(Box::new(Ensemble::new()), weights) })
    }

    /// The mode.
    pub fn execution(&self) -> Execution {
        self.execution
    }

    /// Forgets the previous episode's chunks.
    pub fn start_episode(&mut self) {
        match &mut self.buffer {
            Buffer::Selector(e, _) => e.clear(),
            Buffer::Exact(e, _) => e.clear(),
        }
    }

    /// Adds a chunk whose first action is the target of step `step`.
    ///
    /// # Errors
    /// A chunk longer than [`FIRMWARE_MAX_CHUNK`], empty, or older than the last.
    pub fn push(&mut self, step: usize, chunk: &[Row]) -> Result<()> {
        ensure!(
            chunk.len() <= FIRMWARE_MAX_CHUNK,
            "ACT's chunk of {} actions is longer than the {FIRMWARE_MAX_CHUNK} the firmware buffers",
            chunk.len()
        );
        let step = u32::try_from(step)?;
        let rows = match &mut self.buffer {
            Buffer::Selector(e, _) => e.begin(step, chunk.len())?,
            Buffer::Exact(e, _) => e.begin(step, chunk.len())?,
        };
        rows.copy_from_slice(chunk);
        Ok(())
    }

    /// The target of step `step`.
    ///
    /// # Errors
    /// No chunk covers the step.
    pub fn target(&self, step: usize) -> Result<Row> {
        let step = u32::try_from(step)?;
        let newest = |start: u32, rows: &[Row]| -> Result<Row> {
            let i = step.checked_sub(start).map(|i| i as usize).filter(|&i| i < rows.len());
            i.map(|i| rows[i]).ok_or_else(|| anyhow::anyhow!("the newest chunk does not cover step {step}"))
        };
        Ok(match (&self.buffer, self.execution) {
            (Buffer::Selector(e, _), Execution::Plain) => {
                let (start, rows) = e.newest().ok_or_else(|| anyhow::anyhow!("no chunk yet"))?;
                newest(start, rows)?
            }
            (Buffer::Exact(e, _), Execution::Plain) => {
                let (start, rows) = e.newest().ok_or_else(|| anyhow::anyhow!("no chunk yet"))?;
                newest(start, rows)?
            }
            (Buffer::Selector(e, w), Execution::Ensembled) => e.target(step, w)?,
            (Buffer::Exact(e, w), Execution::Ensembled) => e.target(step, w)?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chunk(base: f32, len: usize) -> Vec<Row> {
        (0..len).map(|t| [base + t as f32; 14]).collect()
    }

    #[test]
    fn plain_runs_the_newest_chunk_and_ensembled_averages() {
        for mut stream in
            [ChunkStream::selector(Execution::Plain), ChunkStream::exact(Execution::Plain, ACT_DECAY).unwrap()]
        {
            stream.start_episode();
            stream.push(0, &chunk(0.0, 100)).unwrap();
            stream.push(30, &chunk(1000.0, 100)).unwrap();
            assert_eq!(stream.target(31).unwrap()[0], 1001.0);
            assert!(stream.target(29).is_err());
        }
        let mut stream = ChunkStream::selector(Execution::Ensembled);
        stream.push(0, &chunk(0.0, 100)).unwrap();
        assert_eq!(stream.target(5).unwrap()[0], 5.0, "one chunk: its own action");
        stream.push(30, &chunk(1000.0, 100)).unwrap();
        let w = Weights::<4>::new(ACT_DECAY).unwrap();
        let expect = (31.0 * w.get(0) + 1001.0 * w.get(1)) / (w.get(0) + w.get(1));
        assert_eq!(stream.target(31).unwrap()[0], expect);
        stream.start_episode();
        assert!(stream.target(31).is_err(), "a new episode forgets the chunks");
    }

    #[test]
    fn the_selector_buffer_keeps_four_chunks_the_exact_one_all() {
        let (mut fw, mut exact) =
            (ChunkStream::selector(Execution::Ensembled), ChunkStream::exact(Execution::Ensembled, ACT_DECAY).unwrap());
        for i in 0..6 {
            fw.push(i * 10, &chunk(i as f32 * 100.0, 100)).unwrap();
            exact.push(i * 10, &chunk(i as f32 * 100.0, 100)).unwrap();
        }
        assert_ne!(fw.target(55).unwrap(), exact.target(55).unwrap());
    }

    #[test]
    fn the_trigger_buffer_is_exact_for_chunks_ten_steps_apart() {
        let mut with_trigger = ChunkStream::selector_with_trigger(Execution::Ensembled);
        let mut exact = ChunkStream::exact(Execution::Ensembled, ACT_DECAY).unwrap();
        for i in 0..30 {
            with_trigger.push(i * 10, &chunk(i as f32 * 100.0, 100)).unwrap();
            exact.push(i * 10, &chunk(i as f32 * 100.0, 100)).unwrap();
            for step in i * 10..i * 10 + 10 {
                assert_eq!(with_trigger.target(step).unwrap(), exact.target(step).unwrap(), "step {step}");
            }
        }
    }
}
