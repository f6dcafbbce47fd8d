//! `render`: one camera frame of a scene, or of a task's seeded reset state,
//! as a PNG for a person to look at.

use std::path::Path;

use anyhow::{ensure, Result};

use super::env::{AlohaEnv, EnvConfig, RenderSettings};
use super::task::Task;
use super::{image, CameraRenderer, RenderOptions, Scene, TOP_CAMERA};

/// Refuses an output path that is not a `.png` file, so that a typo never
/// writes a picture over another kind of file.
///
/// # Errors
/// When `out` does not end in `.png`.
pub fn check_png_path(out: &Path) -> Result<()> {
    ensure!(
        out.extension().is_some_and(|e| e.eq_ignore_ascii_case("png")),
        "--out {} must be a .png file",
        out.display()
    );
    Ok(())
}

/// Renders `camera` of the scene file `scene_name` after `steps` physics
/// steps into the PNG `out`; returns the count of strongly red pixels.
///
/// # Errors
/// A non-PNG path, an unknown scene or camera, or a rendering failure.
pub fn render_scene(
    scene_name: &str,
    steps: usize,
    camera: &str,
    settings: RenderSettings,
    out: &Path,
) -> Result<usize> {
    check_png_path(out)?;
    let mut scene = Scene::load(scene_name)?;
    scene.step(steps);
    let options = RenderOptions { shadows: settings.shadows, msaa_samples: settings.msaa_samples };
    let mut renderer = CameraRenderer::new(&mut scene, camera, settings.height, settings.width, options)?;
    let rgb = renderer.render(&mut scene)?;
    image::write_png(out, rgb, settings.height, settings.width)?;
    Ok(image::count_strongly_red(rgb))
}

/// Renders the reset state of `task` for `seed` from `camera` into the PNG
/// `out`. Task views come from the `top` camera, the one ACT sees.
///
/// # Errors
/// A non-PNG path, another camera than `top`, or a rendering failure.
pub fn render_task(task: Task, seed: u64, camera: &str, settings: RenderSettings, out: &Path) -> Result<()> {
    check_png_path(out)?;
    ensure!(
        camera == TOP_CAMERA,
        "--camera {camera:?}: a task's reset state renders from the `{TOP_CAMERA}` camera only; use --scene for \
         another camera"
    );
    let config = EnvConfig { render: settings, ..EnvConfig::default() };
    let mut env = AlohaEnv::new(task, config)?;
    env.reset(seed)?;
    let rgb = env.render_top()?;
    image::write_png(out, rgb, settings.height, settings.width)
}
