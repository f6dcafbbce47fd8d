//! Episodes in ACT's HDF5 layout, one `episode_{i}.hdf5` per episode:
//!
//! - `/observations/qpos` (T, 14) and `/observations/qvel` (T, 14), float32;
//! - `/observations/images/top` (T, H, W, 3) uint8, chunked per frame;
//! - `/action` (T, 14) float32;
//! - root attributes `sim = true` and this project's metadata ([`EpisodeMetadata`]).
//!
//! Writes go to a hidden temporary name that is renamed into place only once
//! the file is complete, so a partial episode never looks like one. The
//! reader accepts float32 or float64 arrays, files without this project's
//! metadata (original ACT recordings), and resizes images to the size asked
//! for (ACT's 480x640 to e.g. 120x160).

use std::path::{Path, PathBuf};

use anyhow::{bail, ensure, Context, Result};
use hdf5::types::VarLenUnicode;
use hdf5_metno as hdf5;
use serde::{Deserialize, Serialize};

use crate::sim::env::RenderSettings;
use crate::sim::task::ACTION_DIM;

/// Path of the qpos dataset.
pub const QPOS: &str = "/observations/qpos";
/// Path of the qvel dataset.
pub const QVEL: &str = "/observations/qvel";
/// Path of the `top` camera images.
pub const IMAGES_TOP: &str = "/observations/images/top";
/// Path of the actions.
pub const ACTION: &str = "/action";

/// This project's metadata of an episode, stored as root attributes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMetadata {
    /// Task id, e.g. `sim_transfer_cube_scripted`.
    pub task_id: String,
    /// Seed of the object poses (and of the human-proxy noise).
    pub seed: u64,
    /// `scripted` or `human-proxy`.
    pub demo_source: String,
    /// How the images were rendered.
    pub render: RenderSettings,
    /// Torquescale of the end-effector welds used to make the demonstration.
    pub weld_torquescale: f64,
    /// Generator parameters as JSON (human-proxy; `{}` for scripted).
    pub generator_params: String,
    /// Maximum reward of the replay.
    pub max_reward: u8,
    /// Whether reward 4 held for 10 consecutive steps.
    pub held_success: bool,
    /// Iterations of tracking-error compensation of the joint-space replay
    /// (0: ACT's raw replay); `None` in files written before it was kept.
    pub tracking_iterations: Option<u64>,
}

/// One episode in memory. Row `t` of `qpos`, `qvel` and frame `t` of
/// `images` are observed before `action[t]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Episode {
    /// Joint observations, T rows.
    pub qpos: Vec<[f32; ACTION_DIM]>,
    /// Joint velocity observations, T rows.
    pub qvel: Vec<[f32; ACTION_DIM]>,
    /// Actions, T rows.
    pub action: Vec<[f32; ACTION_DIM]>,
    /// Image height.
    pub height: usize,
    /// Image width.
    pub width: usize,
    /// `T * height * width * 3` bytes of the `top` images, `(T, H, W, 3)`.
    pub images: Vec<u8>,
    /// This project's metadata; `None` for files without it (original ACT files).
    pub metadata: Option<EpisodeMetadata>,
}

impl Episode {
    /// Number of steps T.
    pub fn len(&self) -> usize {
        self.action.len()
    }

    /// Whether T is 0.
    pub fn is_empty(&self) -> bool {
        self.action.is_empty()
    }

    /// Frame `t` as `height * width * 3` bytes.
    pub fn frame(&self, t: usize) -> &[u8] {
        let n = self.height * self.width * 3;
        &self.images[t * n..(t + 1) * n]
    }

    /// Checks that the arrays agree in length and size.
    ///
    /// # Errors
    /// Fails on any mismatch or an empty episode.
    pub fn validate(&self) -> Result<()> {
        let t = self.action.len();
        ensure!(t > 0, "an episode needs at least one step");
        ensure!(self.qpos.len() == t && self.qvel.len() == t, "qpos, qvel and action lengths differ");
        ensure!(self.height > 0 && self.width > 0, "image size {}x{} is empty", self.height, self.width);
        ensure!(
            self.images.len() == t * self.height * self.width * 3,
            "{} image bytes do not make {t} frames of {}x{}x3",
            self.images.len(),
            self.height,
            self.width
        );
        Ok(())
    }
}

/// The file name of episode `index`: `episode_{index}.hdf5`.
pub fn episode_file_name(index: usize) -> String {
    format!("episode_{index}.hdf5")
}

/// Writes `episode` to `path` (temporary name, then rename). Images are
/// stored uncompressed (`compress_images = false`, ACT's layout) or with
/// gzip level 4, which h5py reads as well.
///
/// # Errors
/// Fails when the episode is inconsistent or the file cannot be written.
pub fn write_episode(path: &Path, episode: &Episode, compress_images: bool) -> Result<()> {
    episode.validate()?;
    // The caller decided `path` may be written (it owns the folder).
    let out = guarded_io::Output::file(path).continues().open()?;
    out.write_with(|tmp| write_to(tmp, episode, compress_images))
        .with_context(|| format!("cannot write episode {}", path.display()))
}

/// Writes `episode` as `name` inside the folder output `out` (temporary
/// name, then rename), as [`write_episode`] does.
///
/// # Errors
/// As [`write_episode`].
pub fn write_episode_in(out: &guarded_io::Output, name: &str, episode: &Episode, compress_images: bool) -> Result<()> {
    episode.validate()?;
    out.write_in_with(name, |tmp| write_to(tmp, episode, compress_images))
        .with_context(|| format!("cannot write episode {}", out.path().join(name).display()))
}

fn rows_f32(rows: &[[f32; ACTION_DIM]]) -> Vec<f32> {
    rows.iter().flatten().copied().collect()
}

fn write_to(path: &Path, ep: &Episode, compress_images: bool) -> Result<()> {
    let t = ep.len();
    let file = hdf5::File::create(path)?;
    let obs = file.create_group("observations")?;
    let images = obs.create_group("images")?;
    for (group, name, rows) in [(&obs, "qpos", &ep.qpos), (&obs, "qvel", &ep.qvel)] {
        group.new_dataset::<f32>().shape([t, ACTION_DIM]).create(name)?.write_raw(&rows_f32(rows))?;
    }
    file.new_dataset::<f32>().shape([t, ACTION_DIM]).create("action")?.write_raw(&rows_f32(&ep.action))?;
    let mut builder = images.new_dataset::<u8>();
    builder = builder.chunk([1, ep.height, ep.width, 3]);
    if compress_images {
        builder = builder.deflate(4);
    }
    builder.shape([t, ep.height, ep.width, 3]).create("top")?.write_raw(&ep.images)?;

    file.new_attr::<bool>().create("sim")?.write_scalar(&true)?;
    if let Some(m) = &ep.metadata {
        let text = |name: &str, value: &str| -> Result<()> {
            let v: VarLenUnicode = value.parse().map_err(|e| anyhow::anyhow!("attribute {name}: {e:?}"))?;
            file.new_attr::<VarLenUnicode>().create(name)?.write_scalar(&v)?;
            Ok(())
        };
        text("task", &m.task_id)?;
        text("demo_source", &m.demo_source)?;
        text("generator_params", &m.generator_params)?;
        text("render_settings", &serde_json::to_string(&m.render)?)?;
        file.new_attr::<u64>().create("seed")?.write_scalar(&m.seed)?;
        file.new_attr::<f64>().create("weld_torquescale")?.write_scalar(&m.weld_torquescale)?;
        file.new_attr::<u8>().create("max_reward")?.write_scalar(&m.max_reward)?;
        file.new_attr::<bool>().create("held_success")?.write_scalar(&m.held_success)?;
        if let Some(n) = m.tracking_iterations {
            file.new_attr::<u64>().create("tracking_iterations")?.write_scalar(&n)?;
        }
        file.new_attr::<u64>().create("render_height")?.write_scalar(&(m.render.height as u64))?;
        file.new_attr::<u64>().create("render_width")?.write_scalar(&(m.render.width as u64))?;
    }
    file.flush()?;
    file.close()?;
    Ok(())
}

/// Opens dataset `name` of `file` (at `path`, for messages).
fn dataset(file: &hdf5::File, path: &Path, name: &str) -> Result<hdf5::Dataset> {
    file.dataset(name).map_err(|_| anyhow::anyhow!("{}: missing dataset {name}", path.display()))
}

/// Reads a (T, 14) float32 or float64 dataset.
fn read_rows(file: &hdf5::File, path: &Path, name: &str) -> Result<Vec<[f32; ACTION_DIM]>> {
    let ds = dataset(file, path, name)?;
    let shape = ds.shape();
    ensure!(
        shape.len() == 2 && shape[1] == ACTION_DIM,
        "{}: dataset {name} has shape {shape:?}, expected (T, {ACTION_DIM})",
        path.display()
    );
    let dtype = ds.dtype().with_context(|| format!("{}: dataset {name}: unreadable type", path.display()))?;
    let flat: Vec<f32> = if dtype.is::<f32>() {
        ds.read_raw::<f32>()
    } else if dtype.is::<f64>() {
        ds.read_raw::<f64>().map(|v| v.into_iter().map(|x| x as f32).collect())
    } else {
        bail!("{}: dataset {name} has type {:?}, expected float32 or float64", path.display(), dtype.to_descriptor());
    }
    .with_context(|| format!("{}: cannot read dataset {name} (truncated file?)", path.display()))?;
    Ok(flat.chunks_exact(ACTION_DIM).map(|r| std::array::from_fn(|i| r[i])).collect())
}

fn read_text_attr(file: &hdf5::File, name: &str) -> Result<String> {
    Ok(file.attr(name)?.read_scalar::<VarLenUnicode>()?.as_str().to_string())
}

fn read_metadata(file: &hdf5::File, path: &Path) -> Result<Option<EpisodeMetadata>> {
    if file.attr("task").is_err() {
        return Ok(None);
    }
    let read = || -> Result<EpisodeMetadata> {
        Ok(EpisodeMetadata {
            task_id: read_text_attr(file, "task")?,
            seed: file.attr("seed")?.read_scalar()?,
            demo_source: read_text_attr(file, "demo_source")?,
            render: serde_json::from_str(&read_text_attr(file, "render_settings")?)?,
            weld_torquescale: file.attr("weld_torquescale")?.read_scalar()?,
            generator_params: read_text_attr(file, "generator_params")?,
            max_reward: file.attr("max_reward")?.read_scalar()?,
            held_success: file.attr("held_success")?.read_scalar()?,
            tracking_iterations: match file.attr("tracking_iterations") {
                Ok(attr) => Some(attr.read_scalar()?),
                Err(_) => None,
            },
        })
    };
    read().map(Some).with_context(|| format!("{}: bad metadata attributes", path.display()))
}

/// Reads the episode at `path`. With `image_size = Some((h, w))` the images
/// are resized to `h` x `w` when stored at another size (box filter for
/// whole-number factors such as 480x640 to 120x160, bilinear otherwise).
///
/// # Errors
/// Fails, naming the file and the dataset, when the file is not HDF5 or is
/// truncated, a dataset is missing, has the wrong shape or type, or the
/// datasets disagree in length.
pub fn read_episode(path: &Path, image_size: Option<(usize, usize)>) -> Result<Episode> {
    let file = hdf5::File::open(path).map_err(|e| {
        anyhow::anyhow!("{}: cannot open as HDF5 (missing, truncated or not HDF5): {e}", path.display())
    })?;
    let qpos = read_rows(&file, path, QPOS)?;
    let qvel = read_rows(&file, path, QVEL)?;
    let action = read_rows(&file, path, ACTION)?;
    let t = action.len();
    for (name, n) in [(QPOS, qpos.len()), (QVEL, qvel.len())] {
        ensure!(n == t, "{}: dataset {name} has {n} steps but {ACTION} has {t}", path.display());
    }
    let ds = dataset(&file, path, IMAGES_TOP)?;
    let shape = ds.shape();
    ensure!(
        shape.len() == 4 && shape[3] == 3 && shape[0] == t,
        "{}: dataset {IMAGES_TOP} has shape {shape:?}, expected ({t}, H, W, 3)",
        path.display()
    );
    let dtype = ds.dtype().with_context(|| format!("{}: dataset {IMAGES_TOP}: unreadable type", path.display()))?;
    ensure!(
        dtype.is::<u8>(),
        "{}: dataset {IMAGES_TOP} has type {:?}, expected uint8",
        path.display(),
        dtype.to_descriptor()
    );
    let raw = ds
        .read_raw::<u8>()
        .with_context(|| format!("{}: cannot read dataset {IMAGES_TOP} (truncated file?)", path.display()))?;
    let (h, w) = (shape[1], shape[2]);
    let (height, width) = image_size.unwrap_or((h, w));
    ensure!(height > 0 && width > 0, "cannot resize images to {height}x{width}");
    let images = if (height, width) == (h, w) {
        raw
    } else {
        raw.chunks_exact(h * w * 3).flat_map(|f| resize_rgb(f, h, w, height, width)).collect()
    };
    let metadata = read_metadata(&file, path)?;
    Ok(Episode { qpos, qvel, action, height, width, images, metadata })
}

/// Where `replay` writes an episode's frames.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ReplayTarget {
    /// One animated GIF that plays in real time.
    Gif(PathBuf),
    /// A folder of `frame_0000.png`, ...
    PngFolder(PathBuf),
}

impl ReplayTarget {
    /// The target `out` names: a `.gif` file, or a folder (a path without
    /// an extension).
    ///
    /// # Errors
    /// Any other extension (`.png` included: one PNG cannot hold the frames).
    pub fn of(out: &Path) -> Result<Self> {
        match out.extension().map(|e| e.to_string_lossy().to_ascii_lowercase()) {
            Some(e) if e == "gif" => Ok(Self::Gif(out.to_path_buf())),
            None => Ok(Self::PngFolder(out.to_path_buf())),
            Some(e) => bail!(
                "--out {}: a .{e} file cannot hold an episode's frames; give a .gif file, or a folder (no \
                 extension) for PNG frames",
                out.display()
            ),
        }
    }
}

/// Writes every `every`-th `top` frame of the episode at `episode_path` to
/// `target`; returns the episode and the number of frames written.
///
/// # Errors
/// An unreadable episode, `every` = 0, or a failed write.
pub fn replay(episode_path: &Path, target: &ReplayTarget, every: usize, progress: bool) -> Result<(Episode, usize)> {
    ensure!(every > 0, "--every must be positive");
    let episode = read_episode(episode_path, None)?;
    let frames: Vec<usize> = (0..episode.len()).step_by(every).collect();
    match target {
        ReplayTarget::Gif(path) => {
            let images: Vec<&[u8]> = frames.iter().map(|&t| episode.frame(t)).collect();
            // 50 Hz control: each shown frame stands for `every` steps of 20 ms.
            let delay_ms = (crate::sim::task::CONTROL_DT * 1000.0 * every as f64).round() as u32;
            crate::sim::image::write_gif(path, &images, episode.height, episode.width, delay_ms)?;
        }
        ReplayTarget::PngFolder(dir) => {
            let bar = if progress {
                crate::progress::bar(frames.len() as u64, "frames")
            } else {
                indicatif::ProgressBar::hidden()
            };
            for &t in &frames {
                let path = dir.join(format!("frame_{t:04}.png"));
                crate::sim::image::write_png(&path, episode.frame(t), episode.height, episode.width)?;
                bar.inc(1);
            }
            bar.finish_and_clear();
        }
    }
    Ok((episode, frames.len()))
}

/// Resizes a packed RGB frame from `h` x `w` to `nh` x `nw`: the mean of
/// each block when both factors are whole numbers, bilinear otherwise.
pub fn resize_rgb(src: &[u8], h: usize, w: usize, nh: usize, nw: usize) -> Vec<u8> {
    assert_eq!(src.len(), h * w * 3, "frame size");
    let mut out = Vec::with_capacity(nh * nw * 3);
    if h % nh == 0 && w % nw == 0 {
        let (fy, fx) = (h / nh, w / nw);
        let area = (fy * fx) as u32;
        for y in 0..nh {
            for x in 0..nw {
                let mut sum = [0u32; 3];
                for dy in 0..fy {
                    let row = (y * fy + dy) * w;
                    for dx in 0..fx {
                        let p = (row + x * fx + dx) * 3;
                        for c in 0..3 {
                            sum[c] += u32::from(src[p + c]);
                        }
                    }
                }
                out.extend(sum.map(|s| ((s + area / 2) / area) as u8));
            }
        }
        return out;
    }
    let sample = |y: usize, x: usize, c: usize| f64::from(src[(y * w + x) * 3 + c]);
    for y in 0..nh {
        let sy = ((y as f64 + 0.5) * h as f64 / nh as f64 - 0.5).clamp(0.0, (h - 1) as f64);
        let (y0, fy) = (sy.floor() as usize, sy.fract());
        let y1 = (y0 + 1).min(h - 1);
        for x in 0..nw {
            let sx = ((x as f64 + 0.5) * w as f64 / nw as f64 - 0.5).clamp(0.0, (w - 1) as f64);
            let (x0, fx) = (sx.floor() as usize, sx.fract());
            let x1 = (x0 + 1).min(w - 1);
            for c in 0..3 {
                let top = sample(y0, x0, c) * (1.0 - fx) + sample(y0, x1, c) * fx;
                let bottom = sample(y1, x0, c) * (1.0 - fx) + sample(y1, x1, c) * fx;
                out.push((top * (1.0 - fy) + bottom * fy).round() as u8);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_resize_averages_blocks() {
        // 2x4 frame, factor 2 both ways -> 1x2.
        let mut src = vec![0u8; 2 * 4 * 3];
        for (i, p) in src.chunks_exact_mut(3).enumerate() {
            p.copy_from_slice(&[i as u8 * 10, 100, 255]);
        }
        let out = resize_rgb(&src, 2, 4, 1, 2);
        // Block 0: pixels 0,1,4,5 -> red mean 25; block 1: 2,3,6,7 -> 45.
        assert_eq!(out, vec![25, 100, 255, 45, 100, 255]);
    }

    #[test]
    fn bilinear_resize_keeps_constant_frames() {
        let src = vec![77u8; 5 * 7 * 3];
        assert_eq!(resize_rgb(&src, 5, 7, 3, 4), vec![77u8; 3 * 4 * 3]);
    }
}
