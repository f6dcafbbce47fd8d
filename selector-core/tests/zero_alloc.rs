//! The core never allocates: a counting global allocator sees 0 allocations
//! across decode, f32 select, q8 select, sampling and the reward.

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use common::{features, params, Rng, PAPER};
use selector_core::encode::{calibrate, encode_f32, encode_q8};
use selector_core::reward::{
    paper_reward, semi_markov_reward, stage_shaping, ChunkOutcome, RewardConfig, SemiMarkovConfig,
};
use selector_core::{Model, Scratch};

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

// SAFETY: forwards to the system allocator unchanged; only counts calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> usize {
    ALLOCATIONS.with(Cell::get)
}

#[test]
fn decode_select_and_reward_do_not_allocate() {
    let mut rng = Rng(77);
    let p = params(&mut rng, 96, 48, &PAPER, true);
    let feats = features(&mut rng, &p, 16);
    let cal = calibrate(&p, feats.iter().map(Vec::as_slice)).unwrap();
    let f32_image = encode_f32(&p).unwrap();
    let q8_image = encode_q8(&p, &cal).unwrap();
    let mut scratch = Box::new(Scratch::<128, 64>::new());
    let stages = [2u8; 70];
    let x = feats[3].as_slice();

    let before = allocations();
    let mut sink = 0f32;
    for image in [&f32_image, &q8_image] {
        let model = Model::<128, 64>::decode(image.as_bytes()).unwrap();
        let greedy = model.select(x, &mut scratch).unwrap();
        let sampled = model.select_sampled(x, 0.37, &mut scratch).unwrap();
        sink += greedy.log_prob() + greedy.entropy() + sampled.k as f32;
        let outcome =
            ChunkOutcome { stage_rewards: &stages, k: greedy.k.max(70), k_min: 1, k_max: 100, succeeded_before: false };
        sink += paper_reward(&RewardConfig::default(), &outcome).unwrap().total;
        sink += semi_markov_reward(&SemiMarkovConfig::default(), &stages, false).unwrap();
        sink += stage_shaping(4, 1.0, 0, &stages, 0.5, false).unwrap();
        let _ = model.select(&x[..10], &mut scratch).unwrap_err();
    }
    let after = allocations();
    assert!(sink.is_finite());
    assert_eq!(after - before, 0, "the core allocated {} times", after - before);

    // The counter works: a Vec allocates.
    let v: Vec<u8> = Vec::with_capacity(10);
    assert!(allocations() > after);
    drop(v);
}
