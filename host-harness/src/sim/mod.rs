//! Minimal access to the ALOHA MuJoCo scenes: find and load a joint-space MJCF
//! scene, step its physics and render one of its cameras offscreen to RGB.
//!
//! Rendering goes through `mujoco-rs`'s [`MjRenderer`], which opens a headless
//! EGL context on the first EGL device that yields one (on a machine without a
//! GPU that is Mesa's llvmpipe software device). No X display, `MUJOCO_GL` or
//! `EGL_PLATFORM` variable is needed: the renderer asks EGL for its devices
//! directly (`EGL_EXT_device_enumeration`) instead of going through a window
//! system.
//!
//! Built on [`Scene`] and [`CameraRenderer`]:
//! - [`task`]: the two tasks, task ids, ACT's constants, seeded object poses;
//! - [`env`]: the joint-space environment ([`env::AlohaEnv`]);
//! - [`ee`]: the end-effector (mocap) scenes used for scripted demonstrations;
//! - [`reward`]: contact-based stage rewards and success tracking.

pub mod ee;
pub mod env;
pub mod image;
pub mod reward;
pub mod snapshot;
pub mod task;

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use mujoco_rs::prelude::*;
use mujoco_rs::renderer::MjRenderer;

/// Environment variable naming the folder that holds the ALOHA MJCF scenes and
/// meshes. Read at run time first, then at compile time (set by
/// `.cargo/config.toml`).
pub const ASSETS_DIR_VAR: &str = "ALOHA_ASSETS_DIR";

/// Joint-space scene of the cube-transfer task (red cube on the table).
pub const TRANSFER_CUBE_XML: &str = "bimanual_viperx_transfer_cube.xml";

/// Joint-space scene of the peg-insertion task (red peg, blue socket).
pub const INSERTION_XML: &str = "bimanual_viperx_insertion.xml";

/// Both joint-space task scenes, in a fixed order.
pub const TASK_SCENES: [&str; 2] = [TRANSFER_CUBE_XML, INSERTION_XML];

/// Name of the overhead camera that ACT observes.
pub const TOP_CAMERA: &str = "top";

/// The assets folder: `$ALOHA_ASSETS_DIR` at run time if set, otherwise the
/// value it had when this crate was compiled.
///
/// # Errors
/// Fails when neither is set, or when the folder does not exist; the message
/// tells the user to run `cargo xtask setup`.
pub fn assets_dir() -> Result<PathBuf> {
    let dir = std::env::var_os(ASSETS_DIR_VAR)
        .map(PathBuf::from)
        .or_else(|| option_env!("ALOHA_ASSETS_DIR").map(PathBuf::from))
        .with_context(|| format!("{ASSETS_DIR_VAR} is not set; run `cargo xtask setup` to install the ALOHA assets"))?;
    if !dir.is_dir() {
        bail!("the ALOHA assets folder {} does not exist; run `cargo xtask setup` to install it", dir.display());
    }
    Ok(dir)
}

/// Path of the scene `file_name` inside [`assets_dir`]. A name containing a
/// path separator is taken as a path as it stands.
///
/// # Errors
/// Fails when the file does not exist, telling the user to run
/// `cargo xtask setup`.
pub fn scene_path(file_name: &str) -> Result<PathBuf> {
    let given = Path::new(file_name);
    let path = if given.components().count() > 1 { given.to_path_buf() } else { assets_dir()?.join(given) };
    if !path.is_file() {
        bail!("MJCF scene {} not found; run `cargo xtask setup` to install the ALOHA assets", path.display());
    }
    Ok(path)
}

/// Offscreen rendering settings. The default (no shadows, no MSAA) is the
/// fastest on a software renderer.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RenderOptions {
    /// Draw shadows for the lights that the scene marks as shadow casters.
    pub shadows: bool,
    /// Multisample anti-aliasing samples per pixel; 0 turns MSAA off.
    pub msaa_samples: u32,
}

/// The largest image side the offscreen renderer takes (pixels): well inside
/// every GL driver's framebuffer limit (llvmpipe's is 16384).
pub const MAX_RENDER_SIDE: usize = 8192;

/// A loaded MuJoCo model together with its simulation state.
#[derive(Debug)]
pub struct Scene {
    data: MjData<Box<MjModel>>,
    path: PathBuf,
    /// Shadow-casting flag of each light as the MJCF file sets it.
    castshadow_in_file: Vec<bool>,
}

impl Scene {
    /// Loads the scene `file_name` (e.g. [`TRANSFER_CUBE_XML`]) from the
    /// assets folder (see [`scene_path`]) and resets it to its first keyframe
    /// if it has one, holding that pose (see [`Scene::hold_pose`]).
    ///
    /// # Errors
    /// Fails when the file is missing or MuJoCo cannot compile it.
    pub fn load(file_name: &str) -> Result<Self> {
        Self::from_path(&scene_path(file_name)?)
    }

    /// Loads an MJCF file from `path`, like [`Scene::load`].
    ///
    /// # Errors
    /// Fails when MuJoCo cannot load or compile the file.
    pub fn from_path(path: &Path) -> Result<Self> {
        let model = MjModel::from_xml(path).with_context(|| format!("MuJoCo could not load {}", path.display()))?;
        let mut scene = Self::from_model(model, path);
        if scene.model().ffi().nkey > 0 {
            scene.reset_to_keyframe(0)?;
        }
        Ok(scene)
    }

    /// Wraps an already compiled `model` (e.g. one whose parameters were
    /// changed after loading) that came from `path`, in its default state.
    pub fn from_model(model: MjModel, path: &Path) -> Self {
        let castshadow_in_file = model.light_castshadow().to_vec();
        let mut data = MjData::new(Box::new(model));
        data.forward();
        Self { data, path: path.to_path_buf(), castshadow_in_file }
    }

    /// Advances one control step of `substeps` physics steps the way
    /// dm_control does: each step integrates (`mj_step2`) and then updates
    /// positions and contacts (`mj_step1`), so contacts and body poses match
    /// the state reached. Requires the position stage to be current on entry
    /// (true after [`Scene::from_model`], a reset followed by `forward`, or a
    /// previous call).
    pub fn step_control(&mut self, substeps: usize) {
        for _ in 0..substeps {
            self.data.step2();
            self.data.step1();
        }
    }

    /// The file this scene was loaded from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The compiled model.
    pub fn model(&self) -> &MjModel {
        self.data.model()
    }

    /// The simulation state.
    pub fn data(&self) -> &MjData<Box<MjModel>> {
        &self.data
    }

    /// The simulation state, mutably (e.g. to write `ctrl`).
    pub fn data_mut(&mut self) -> &mut MjData<Box<MjModel>> {
        &mut self.data
    }

    /// Simulated time in seconds.
    pub fn time(&self) -> f64 {
        self.data.ffi().time
    }

    /// Resets the state to keyframe `key` and sets the controls to hold it.
    ///
    /// # Errors
    /// Fails when the model has no keyframe `key`.
    pub fn reset_to_keyframe(&mut self, key: usize) -> Result<()> {
        self.data.reset_keyframe(key).with_context(|| format!("cannot reset to keyframe {key}"))?;
        self.hold_pose();
        self.data.forward();
        Ok(())
    }

    /// Sets the control of each joint-driven actuator to its joint's current
    /// position. The ALOHA arms use position actuators, so this keeps them
    /// where they are instead of letting them fall to `ctrl = 0`.
    pub fn hold_pose(&mut self) {
        let targets: Vec<(usize, f64)> = {
            let model = self.data.model();
            let qpos = self.data.qpos();
            let qposadr = model.jnt_qposadr();
            model
                .actuator_trntype()
                .iter()
                .zip(model.actuator_trnid())
                .enumerate()
                .filter(|(_, (trn, _))| **trn == MjtTrn::mjTRN_JOINT)
                .map(|(i, (_, ids))| (i, qpos[qposadr[ids[0] as usize] as usize]))
                .collect()
        };
        let ctrl = self.data.ctrl_mut();
        for (i, q) in targets {
            ctrl[i] = q;
        }
    }

    /// Advances the physics by `n` steps of the model's timestep.
    pub fn step(&mut self, n: usize) {
        for _ in 0..n {
            self.data.step();
        }
    }

    /// The id of the camera called `name`.
    ///
    /// # Errors
    /// Fails when the model has no such camera.
    pub fn camera_id(&self, name: &str) -> Result<usize> {
        self.model()
            .name_to_id(MjtObjBase::mjOBJ_CAMERA, name)
            .with_context(|| format!("{} has no camera named {name:?}", self.path.display()))
    }

    /// Renders camera `camera` once at `height` x `width` and returns the
    /// row-major RGB bytes (top row first, 3 bytes per pixel). This opens a
    /// new GL context each call; use [`CameraRenderer`] to render repeatedly.
    ///
    /// # Errors
    /// See [`CameraRenderer::new`] and [`CameraRenderer::render`].
    pub fn render_rgb(&mut self, camera: &str, height: usize, width: usize, options: RenderOptions) -> Result<Vec<u8>> {
        let mut renderer = CameraRenderer::new(self, camera, height, width, options)?;
        Ok(renderer.render(self)?.to_vec())
    }

    /// Turns the lights' shadows on (as the file sets them) or all off.
    fn set_shadows(&mut self, on: bool) {
        // SAFETY: only the per-light shadow flags change; no array is resized
        // or re-pointed, so the model layout the wrappers rely on is untouched.
        let castshadow = unsafe { self.data.model_mut() }.light_castshadow_mut();
        for (flag, &in_file) in castshadow.iter_mut().zip(&self.castshadow_in_file) {
            *flag = on && in_file;
        }
    }
}

/// An offscreen renderer bound to one named camera of a [`Scene`], at a fixed
/// image size and [`RenderOptions`].
#[derive(Debug)]
pub struct CameraRenderer {
    renderer: MjRenderer,
    height: usize,
    width: usize,
    options: RenderOptions,
}

impl CameraRenderer {
    /// Opens a GL context and prepares to render `camera` of `scene` at
    /// `height` x `width` pixels. Grows the model's offscreen buffer when it
    /// is smaller than the requested image, and sets its MSAA sample count
    /// from `options`.
    ///
    /// # Errors
    /// Fails when the camera does not exist, a size is zero, or no EGL
    /// context can be opened.
    pub fn new(scene: &mut Scene, camera: &str, height: usize, width: usize, options: RenderOptions) -> Result<Self> {
        if height == 0 || width == 0 {
            bail!("cannot render a {height}x{width} image");
        }
        // Checked here, before MuJoCo sees the size: a framebuffer larger than
        // the GL driver allows is a MuJoCo fatal error (and a MUJOCO_LOG.TXT
        // in the current folder), not an error it returns.
        if height > MAX_RENDER_SIDE || width > MAX_RENDER_SIDE {
            bail!("cannot render a {height}x{width} image: each side must be at most {MAX_RENDER_SIDE} pixels");
        }
        let camera_id = scene.camera_id(camera)?;
        let global = &mut scene.data.model_vis_mut().global;
        global.offwidth = global.offwidth.max(width as i32);
        global.offheight = global.offheight.max(height as i32);
        scene.data.model_vis_mut().quality.offsamples = options.msaa_samples as i32;

        let renderer = MjRenderer::builder()
            .width(width as u32)
            .height(height as u32)
            .rgb(true)
            .depth(false)
            .camera(MjvCamera::new_fixed(camera_id))
            .build(scene.model())
            .context("could not open an offscreen OpenGL (EGL) context")?;
        Ok(Self { renderer, height, width, options })
    }

    /// Image height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Image width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Draws the current state of `scene` and returns the RGB bytes, row
    /// major, top row first, 3 bytes per pixel (`height * width * 3` in all).
    /// The slice is valid until the next render.
    ///
    /// # Errors
    /// Fails when the GL context cannot be made current or reading the
    /// pixels fails.
    pub fn render(&mut self, scene: &mut Scene) -> Result<&[u8]> {
        scene.set_shadows(self.options.shadows);
        self.renderer.sync_data(&mut scene.data).context("cannot update the render scene")?;
        self.renderer.render().context("offscreen render failed")?;
        self.renderer.rgb_flat().context("the renderer holds no RGB buffer")
    }
}
