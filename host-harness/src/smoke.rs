//! `smoke`: the first thing to run. Checks that MuJoCo loads, steps and
//! renders both ALOHA task scenes offscreen, and that libtorch trains and
//! round-trips safetensors (about 5 s).
// direct-writes: a scratch folder in the system temp dir, named by process id and removed after the check

use std::time::Instant;

use anyhow::{ensure, Result};

use crate::sim::{self, image, CameraRenderer, RenderOptions, Scene};
use crate::torch_check;

/// Image size used by `smoke` (ACT's camera resolution divided by four).
const SMOKE_HEIGHT: usize = 120;
/// See [`SMOKE_HEIGHT`].
const SMOKE_WIDTH: usize = 160;

/// Runs the MuJoCo and libtorch checks, printing what it measures:
/// `steps` physics steps before rendering, `timing_frames` frames per
/// render setting (0 skips the timing), `adam_steps` steps of the MLP fit.
///
/// # Errors
/// The first check that fails, saying what was wrong.
pub fn smoke(steps: usize, timing_frames: usize, adam_steps: usize) -> Result<()> {
    for file in sim::TASK_SCENES {
        let mut scene = Scene::load(file)?;
        scene.step(steps);
        let mut renderer =
            CameraRenderer::new(&mut scene, sim::TOP_CAMERA, SMOKE_HEIGHT, SMOKE_WIDTH, RenderOptions::default())?;
        let rgb = renderer.render(&mut scene)?;
        let red = image::count_strongly_red(rgb);
        println!(
            "{file}: t = {:.3} s, {SMOKE_HEIGHT}x{SMOKE_WIDTH} `{}` frame, {red} strongly red pixels",
            scene.time(),
            sim::TOP_CAMERA
        );
        ensure!(!image::is_uniform(rgb), "{file}: the rendered frame is a single colour");
        ensure!(red > 0, "{file}: no red object in view");

        if timing_frames > 0 {
            let settings = [
                ("defaults", RenderOptions::default()),
                ("shadows", RenderOptions { shadows: true, ..RenderOptions::default() }),
                ("MSAA x4", RenderOptions { msaa_samples: 4, ..RenderOptions::default() }),
            ];
            for (label, options) in settings {
                let mut renderer =
                    CameraRenderer::new(&mut scene, sim::TOP_CAMERA, SMOKE_HEIGHT, SMOKE_WIDTH, options)?;
                renderer.render(&mut scene)?; // warm-up: first frame uploads meshes
                let start = Instant::now();
                for _ in 0..timing_frames {
                    renderer.render(&mut scene)?;
                }
                let ms = start.elapsed().as_secs_f64() * 1e3 / timing_frames as f64;
                println!("  render {ms:.2} ms/frame ({label})");
            }
        }
    }

    tch::manual_seed(0);
    let vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let net = torch_check::sine_mlp(&vs.root());
    let (x, y) = torch_check::sine_batch(256);
    let report = torch_check::fit(&vs, &net, &x, &y, adam_steps, 1e-2)?;
    println!(
        "tch MLP sin(x): loss {:.5} -> {:.5} after {adam_steps} Adam steps",
        report.initial_loss, report.final_loss
    );
    ensure!(report.final_loss < 0.5 * report.initial_loss, "the MLP loss did not halve");

    let dir = std::env::temp_dir().join(format!("host-harness-smoke-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let same = torch_check::safetensors_roundtrip(&vs, &net, &dir.join("mlp.safetensors"), &x);
    let _ = std::fs::remove_dir_all(&dir);
    ensure!(same?, "the reloaded MLP gives different outputs");
    println!("tch safetensors save/load: outputs bitwise identical");
    println!("smoke OK");
    Ok(())
}
