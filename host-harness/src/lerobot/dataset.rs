//! `import-dataset`: a LeRobot v3 dataset (parquet frames, mp4 videos,
//! `meta/`) -> this project's ACT-layout HDF5 episodes ([`crate::dataset`]).
//!
//! What a v3 dataset holds, as lerobot 0.6.1 writes it:
//! - `meta/info.json`: `codebase_version` (`v3.x`), `fps`, `features`
//!   (dtype and shape per key), the `data_path` and `video_path` templates;
//! - `meta/episodes/chunk-*/file-*.parquet`: one row per episode with its
//!   `length`, the data file it is in (`data/chunk_index`,
//!   `data/file_index`) and, per camera, its video file and time span
//!   (`videos/<key>/chunk_index`, `file_index`, `from_timestamp`);
//! - `data/chunk-*/file-*.parquet`: one row per frame (`episode_index`,
//!   `frame_index`, `index`, the state and action lists);
//! - `videos/<key>/chunk-*/file-*.mp4`: the episodes' frames back to back.
//!
//! Frames are decoded by the `ffmpeg` command (Debian's, installed by
//! `cargo xtask setup`) into RGB24; frame t of an episode is the frame at
//! `from_timestamp + t / fps`. The HDF5 files keep the video's size
//! (`read_episode` resizes to a model's), with qvel from
//! `observation.velocity` when the dataset has it and zero otherwise.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use anyhow::{bail, ensure, Context, Result};
use parquet::file::reader::{FileReader, SerializedFileReader};
use parquet::record::{Field, Row};
use serde::Serialize;
use serde_json::Value;

use crate::dataset::{episode_file_name, Episode};

/// Which dataset features become the episode's qpos, action and images.
#[derive(Clone, Debug)]
pub struct Keys {
    /// The joint state, 14 values per frame.
    pub state: String,
    /// The action, 14 values per frame.
    pub action: String,
    /// The camera, stored as video.
    pub image: String,
    /// The joint velocity, when the dataset has it.
    pub velocity: String,
}

impl Default for Keys {
    fn default() -> Self {
        Self {
            state: "observation.state".into(),
            action: "action".into(),
            image: "observation.images.top".into(),
            velocity: "observation.velocity".into(),
        }
    }
}

/// What [`import`] wrote; also saved as `lerobot_import.json` beside the episodes.
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    /// The dataset folder.
    pub source: String,
    /// Episodes written.
    pub episodes: usize,
    /// Frames written, all episodes.
    pub frames: usize,
    /// Frame rate of the dataset.
    pub fps: f64,
    /// Image height and width.
    pub image: (usize, usize),
    /// The feature read as qpos.
    pub state_key: String,
    /// The feature read as the action.
    pub action_key: String,
    /// The camera feature decoded as the images.
    pub image_key: String,
    /// Whether qvel came from the dataset (false: zeros).
    pub velocity: bool,
    /// The video codec `meta/info.json` names.
    pub codec: String,
}

/// One episode's row of `meta/episodes`.
#[derive(Clone, Debug)]
struct EpisodeEntry {
    index: i64,
    length: usize,
    data_file: (i64, i64),
    video_file: (i64, i64),
    from_timestamp: f64,
}

fn read_rows(path: &Path) -> Result<Vec<Row>> {
    let file = std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let reader = SerializedFileReader::new(file)
        .with_context(|| format!("{}: not a parquet file (corrupt or truncated?)", path.display()))?;
    let rows = reader.get_row_iter(None).with_context(|| format!("{}: cannot read its rows", path.display()))?;
    rows.map(|r| r.with_context(|| format!("{}: a corrupt row", path.display()))).collect()
}

fn column<'a>(row: &'a Row, name: &str, path: &Path) -> Result<&'a Field> {
    row.get_column_iter()
        .find(|(n, _)| n.as_str() == name)
        .map(|(_, f)| f)
        .with_context(|| format!("{}: column `{name}` is missing", path.display()))
}

fn int(row: &Row, name: &str, path: &Path) -> Result<i64> {
    match column(row, name, path)? {
        Field::Long(v) => Ok(*v),
        Field::Int(v) => Ok(i64::from(*v)),
        other => bail!("{}: column `{name}` holds {other:?}, expected an integer", path.display()),
    }
}

fn float(row: &Row, name: &str, path: &Path) -> Result<f64> {
    match column(row, name, path)? {
        Field::Double(v) => Ok(*v),
        Field::Float(v) => Ok(f64::from(*v)),
        other => bail!("{}: column `{name}` holds {other:?}, expected a number", path.display()),
    }
}

fn vector(row: &Row, name: &str, path: &Path) -> Result<[f32; 14]> {
    let Field::ListInternal(list) = column(row, name, path)? else {
        bail!("{}: column `{name}` is not a list", path.display());
    };
    let values: Vec<f32> = list
        .elements()
        .iter()
        .map(|f| match f {
            Field::Float(v) => Ok(*v),
            Field::Double(v) => Ok(*v as f32),
            other => bail!("{}: column `{name}` holds {other:?}, expected floats", path.display()),
        })
        .collect::<Result<_>>()?;
    ensure!(
        values.len() == 14,
        "{}: column `{name}` has {} values per frame, expected 14",
        path.display(),
        values.len()
    );
    ensure!(values.iter().all(|v| v.is_finite()), "{}: column `{name}` has a non-finite value", path.display());
    Ok(std::array::from_fn(|i| values[i]))
}

/// Fills `{chunk_index:03d}`, `{file_index:03d}` and `{video_key}` of a path template.
fn fill(template: &str, chunk: i64, file: i64, video_key: &str) -> String {
    template
        .replace("{chunk_index:03d}", &format!("{chunk:03}"))
        .replace("{file_index:03d}", &format!("{file:03}"))
        .replace("{video_key}", video_key)
}

/// The feature `key` of `info.json`, checked to have `shape`.
fn feature<'a>(features: &'a serde_json::Map<String, Value>, key: &str, info: &Path) -> Result<&'a Value> {
    features.get(key).with_context(|| {
        let known: Vec<&String> = features.keys().collect();
        format!("{}: the dataset has no feature `{key}` (its features: {known:?})", info.display())
    })
}

fn shape_of(f: &Value, key: &str, info: &Path) -> Result<Vec<usize>> {
    f["shape"]
        .as_array()
        .and_then(|a| a.iter().map(|v| v.as_u64().map(|u| u as usize)).collect::<Option<Vec<_>>>())
        .with_context(|| format!("{}: field `features.{key}.shape` is not a list of sizes", info.display()))
}

fn episode_entries(src: &Path, image_key: &str) -> Result<Vec<EpisodeEntry>> {
    let dir = src.join("meta/episodes");
    let mut files: Vec<PathBuf> = Vec::new();
    for chunk in std::fs::read_dir(&dir).with_context(|| format!("cannot read {}", dir.display()))? {
        let chunk = chunk?.path();
        if chunk.is_dir() {
            for f in std::fs::read_dir(&chunk)? {
                let f = f?.path();
                if f.extension().is_some_and(|e| e == "parquet") {
                    files.push(f);
                }
            }
        }
    }
    files.sort();
    ensure!(!files.is_empty(), "{}: no episode files (chunk-*/file-*.parquet)", dir.display());
    let mut entries = Vec::new();
    for path in &files {
        for row in read_rows(path)? {
            let length = int(&row, "length", path)?;
            ensure!(length > 0, "{}: an episode has length {length}", path.display());
            let v = |field: &str| format!("videos/{image_key}/{field}");
            entries.push(EpisodeEntry {
                index: int(&row, "episode_index", path)?,
                length: length as usize,
                data_file: (int(&row, "data/chunk_index", path)?, int(&row, "data/file_index", path)?),
                video_file: (int(&row, &v("chunk_index"), path)?, int(&row, &v("file_index"), path)?),
                from_timestamp: float(&row, &v("from_timestamp"), path)?,
            });
        }
    }
    entries.sort_by_key(|e| e.index);
    Ok(entries)
}

/// Per episode index: (frame index, state, action, velocity) rows of the data files.
type Frames = BTreeMap<i64, Vec<(i64, [f32; 14], [f32; 14], Option<[f32; 14]>)>>;

fn frames(path: &Path, keys: &Keys, velocity: bool, into: &mut Frames) -> Result<()> {
    for row in read_rows(path)? {
        let episode = int(&row, "episode_index", path)?;
        let vel = if velocity { Some(vector(&row, &keys.velocity, path)?) } else { None };
        into.entry(episode).or_default().push((
            int(&row, "frame_index", path)?,
            vector(&row, &keys.state, path)?,
            vector(&row, &keys.action, path)?,
            vel,
        ));
    }
    Ok(())
}

/// Decodes `count` RGB24 frames of `video` from `start` seconds on.
fn decode(video: &Path, start: f64, fps: f64, count: usize, h: usize, w: usize) -> Result<Vec<u8>> {
    ensure!(video.exists(), "video {} is missing", video.display());
    // Half a frame early, so that a rounded timestamp does not skip the frame.
    let seek = (start - 0.5 / fps).max(0.0);
    let mut child = Command::new("ffmpeg")
        .args(["-v", "error", "-nostdin", "-ss", &format!("{seek:.6}"), "-i"])
        .arg(video)
        .args(["-frames:v", &count.to_string(), "-f", "rawvideo", "-pix_fmt", "rgb24", "-"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .context("cannot run ffmpeg (it decodes the videos; `cargo xtask setup` installs Debian's)")?;
    let mut pixels = Vec::with_capacity(count * h * w * 3);
    child.stdout.take().context("ffmpeg stdout")?.read_to_end(&mut pixels)?;
    let out = child.wait_with_output()?;
    ensure!(
        out.status.success(),
        "ffmpeg cannot decode {}: {}",
        video.display(),
        String::from_utf8_lossy(&out.stderr).trim()
    );
    let got = pixels.len() / (h * w * 3);
    ensure!(
        pixels.len() == count * h * w * 3,
        "video {} has {got} frames of {w}x{h} from {start:.3} s on, the episode has {count} (mismatched frame counts)",
        video.display()
    );
    Ok(pixels)
}

/// Checks the dataset's state, action and camera features: 14 joints
/// each, the camera stored as video of [height, width, 3]. Returns the
/// camera's feature, height and width.
fn checked_features<'a>(
    features: &'a serde_json::Map<String, Value>,
    keys: &Keys,
    info_path: &Path,
) -> Result<(&'a Value, usize, usize)> {
    for key in [&keys.state, &keys.action] {
        let shape = shape_of(feature(features, key, info_path)?, key, info_path)?;
        ensure!(shape == [14], "{}: field `features.{key}.shape` is {shape:?}, expected [14]", info_path.display());
    }
    let camera = feature(features, &keys.image, info_path)?;
    ensure!(
        camera["dtype"] == "video",
        "{}: field `features.{}.dtype` is {}; only cameras stored as video can be imported",
        info_path.display(),
        keys.image,
        camera["dtype"]
    );
    let shape = shape_of(camera, &keys.image, info_path)?;
    ensure!(
        shape.len() == 3 && shape[2] == 3,
        "{}: field `features.{}.shape` is {shape:?}, expected [height, width, 3]",
        info_path.display(),
        keys.image
    );
    let (h, w) = (shape[0], shape[1]);
    Ok((camera, h, w))
}

/// Imports the LeRobot v3 dataset `src` into `out` as `episode_{i}.hdf5`
/// files (written atomically; refused when `out` holds files). `progress`
/// is called with each finished episode.
///
/// # Errors
/// Names the file and field of bad input: a missing file or video, a
/// feature key the dataset lacks, a wrong shape, mismatched frame counts.
pub fn import(src: &Path, out: &Path, keys: &Keys, mut progress: impl FnMut(usize, usize)) -> Result<Report> {
    let output = guarded_io::Output::folder(out).open()?;
    let info_path = src.join("meta/info.json");
    let info: Value = guarded_io::input::read_json(&info_path, "a LeRobot dataset's meta/info.json")?;
    let version = info["codebase_version"].as_str().unwrap_or("");
    ensure!(
        version.starts_with("v3"),
        "{}: field `codebase_version` is {:?}; only the v3 layout can be imported (LeRobot converts older ones with its v30 conversion script)",
        info_path.display(),
        info["codebase_version"]
    );
    let fps = info["fps"].as_f64().with_context(|| format!("{}: field `fps` is not a number", info_path.display()))?;
    ensure!(fps > 0.0, "{}: field `fps` is {fps}", info_path.display());
    let features = info["features"]
        .as_object()
        .with_context(|| format!("{}: field `features` is not an object", info_path.display()))?;
    let (camera, h, w) = checked_features(features, keys, &info_path)?;
    let velocity = features.contains_key(&keys.velocity);
    let template = |field: &str| -> Result<String> {
        Ok(info[field]
            .as_str()
            .with_context(|| format!("{}: field `{field}` is not a string", info_path.display()))?
            .to_string())
    };
    let (data_path, video_path) = (template("data_path")?, template("video_path")?);
    let codec = camera["info"]["video.codec"].as_str().unwrap_or("unknown").to_string();

    let entries = episode_entries(src, &keys.image)?;
    let mut rows: Frames = BTreeMap::new();
    let data_files: std::collections::BTreeSet<(i64, i64)> = entries.iter().map(|e| e.data_file).collect();
    for (chunk, file) in data_files {
        let path = src.join(fill(&data_path, chunk, file, ""));
        ensure!(path.exists(), "data file {} is missing", path.display());
        frames(&path, keys, velocity, &mut rows)?;
    }

    let total = entries.len();
    let mut report = Report {
        source: src.display().to_string(),
        episodes: total,
        frames: 0,
        fps,
        image: (h, w),
        state_key: keys.state.clone(),
        action_key: keys.action.clone(),
        image_key: keys.image.clone(),
        velocity,
        codec,
    };
    output.replace_folder(|tmp| {
        let dir = guarded_io::Output::folder(tmp).continues().open()?;
        for (i, entry) in entries.iter().enumerate() {
            let mut ep_rows = rows.remove(&entry.index).unwrap_or_default();
            ep_rows.sort_by_key(|r| r.0);
            let data_file = src.join(fill(&data_path, entry.data_file.0, entry.data_file.1, ""));
            ensure!(
                ep_rows.len() == entry.length,
                "episode {}: {} has {} frames, meta/episodes says {} (mismatched frame counts)",
                entry.index,
                data_file.display(),
                ep_rows.len(),
                entry.length
            );
            ensure!(
                ep_rows.iter().enumerate().all(|(t, r)| r.0 == t as i64),
                "episode {}: {}: column `frame_index` is not 0, 1, 2, ...",
                entry.index,
                data_file.display()
            );
            let video = src.join(fill(&video_path, entry.video_file.0, entry.video_file.1, &keys.image));
            let images = decode(&video, entry.from_timestamp, fps, entry.length, h, w)
                .with_context(|| format!("episode {}", entry.index))?;
            let episode = Episode {
                qpos: ep_rows.iter().map(|r| r.1).collect(),
                qvel: ep_rows.iter().map(|r| r.3.unwrap_or([0.0; 14])).collect(),
                action: ep_rows.iter().map(|r| r.2).collect(),
                height: h,
                width: w,
                images,
                metadata: None,
            };
            crate::dataset::write_episode_in(&dir, &episode_file_name(i), &episode, true)?;
            report.frames += entry.length;
            progress(i + 1, total);
        }
        dir.write_json_in("lerobot_import.json", &report)
    })?;
    Ok(report)
}
