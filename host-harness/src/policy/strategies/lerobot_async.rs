//! `lerobot_async_<g>`: LeRobot's async robot client, from its documented
//! behaviour, as a baseline under latency. The client keeps a queue of
//! timed actions. When the queue holds at most g·K actions (its
//! `chunk_size_threshold` g, K = ACT's chunk), it sends the current
//! observation; the chunk that comes back is aligned to the step its
//! observation was taken at, its past actions dropped, and its overlap with
//! the queue blended by LeRobot's default `weighted_average`
//! (0.3·queued + 0.7·new); the rest is appended. With an empty queue the
//! robot holds its last target (a starved step).
//!
//! Its rule under latency d: one observation in flight at a time (the one
//! engine), sent on the queue condition; at d = 0 a query every (1 − g)·K
//! steps. `ks` records the steps run between consecutive requests.

use std::any::Any;
use std::collections::VecDeque;
use std::sync::Arc;

use anyhow::{ensure, Result};
use selector_core::chunk::Row;
use selector_core::Execution;

use crate::act::policy::ActPolicy;
use crate::policy::chunk_loop::hold;
use crate::policy::episode::{query, Episode, Strategy};
use crate::policy::name::{threshold, Decay, PolicyRule, Setup, Traits};
use crate::policy::registry::Family;
use crate::sim::env::AlohaEnv;

/// The family.
pub const FAMILY: Family = Family {
    pattern: "lerobot_async_<g>",
    takes_file: false,
    summary: "LeRobot's async client: request when the queue holds <= g*K actions, blend overlaps 0.3 old + 0.7 new",
    parse,
};

/// The weight of the queued action where a new chunk overlaps it
/// (LeRobot's `weighted_average`); the new chunk's is 1 minus it.
pub const QUEUED_WEIGHT: f32 = 0.3;

/// The client with threshold `g`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LerobotAsync {
    /// `chunk_size_threshold`, in [0, 1].
    pub g: f32,
}

fn parse(name: &str) -> Option<Result<Arc<dyn PolicyRule>>> {
    let g = name.strip_prefix("lerobot_async_")?;
    Some(threshold(name, g).and_then(|g| {
        ensure!(g <= 1.0, "bad policy {name}: g is a share of the chunk, in [0, 1]");
        Ok(Arc::new(LerobotAsync { g }) as _)
    }))
}

impl PolicyRule for LerobotAsync {
    fn traits(&self) -> Traits {
        let execution = Execution::Plain;
        Traits { execution, fixed_k: None, chooses_k: false, selector: None, decay: Decay::None, on_mcu: false }
    }

    fn build(&self, setup: &Setup<'_>) -> Result<Box<dyn Strategy>> {
        Ok(Box::new(Client { g: self.g, chunk_len: setup.chunk_len, latency: setup.latency_steps }))
    }

    fn as_any(&self) -> &dyn Any {
        self
    }
}

/// One episode's client.
struct Client {
    g: f32,
    chunk_len: usize,
    latency: usize,
}

/// Blends a new chunk into `queue` (whose front is the target of step
/// `now`): the chunk's row i is the target of step `asked + i`.
fn merge(queue: &mut VecDeque<Row>, chunk: &[Row], asked: usize, now: usize) {
    let new_weight = 1.0 - QUEUED_WEIGHT;
    for (j, row) in chunk.iter().skip(now - asked).enumerate() {
        match queue.get_mut(j) {
            Some(old) => {
                for (o, n) in old.iter_mut().zip(row) {
                    *o = QUEUED_WEIGHT * *o + new_weight * n;
                }
            }
            None => queue.push_back(*row),
        }
    }
}

impl Strategy for Client {
    fn run(&mut self, act: &ActPolicy, env: &mut AlohaEnv, ep: &mut Episode) -> Result<()> {
        let threshold = self.g * self.chunk_len as f32;
        let mut queue: VecDeque<Row> = VecDeque::with_capacity(self.chunk_len);
        let mut in_flight: Option<(usize, Vec<Row>)> = None;
        let mut last: Option<Row> = None;
        loop {
            let now = ep.record.steps;
            if in_flight.is_none() && queue.len() as f32 <= threshold {
                let q = query(act, env, ep, false)?;
                ep.record.ks.push(0);
                in_flight = Some((now, q.chunk));
            }
            if in_flight.as_ref().is_some_and(|(asked, _)| asked + self.latency == now) {
                let (asked, chunk) = in_flight.take().expect("checked above");
                merge(&mut queue, &chunk, asked, now);
            }
            let target = match queue.pop_front() {
                Some(target) => target,
                None => hold(last, env, ep),
            };
            last = Some(target);
            if let Some(k) = ep.record.ks.last_mut() {
                *k += 1;
            }
            if ep.step(env, &target)?.done {
                return Ok(());
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_arriving_chunk_drops_its_past_blends_the_overlap_and_appends_the_rest() {
        let mut queue: VecDeque<Row> = (0..3).map(|_| [1.0; 14]).collect();
        let chunk: Vec<Row> = (0..6).map(|i| [10.0 + i as f32; 14]).collect();
        // Asked at step 4, arriving at step 6: rows 0 and 1 are past.
        merge(&mut queue, &chunk, 4, 6);
        let firsts: Vec<f32> = queue.iter().map(|r| r[0]).collect();
        assert_eq!(firsts, [0.3 + 0.7 * 12.0, 0.3 + 0.7 * 13.0, 0.3 + 0.7 * 14.0, 15.0]);
    }

    #[test]
    fn g_is_a_share_of_the_chunk_with_one_spelling() {
        assert!(parse("lerobot_async_0.5").unwrap().is_ok());
        assert!(parse("lerobot_async_1.5").unwrap().is_err());
        assert!(parse("lerobot_async_0.50").unwrap().is_err());
        assert!(parse("fixed_k50").is_none());
    }
}
