//! ACT-layout HDF5 episodes: round trip, ACT-size images resized on load,
//! and a clear error for each kind of bad file.

use std::path::{Path, PathBuf};

use hdf5_metno as hdf5;
use host_harness::dataset::{read_episode, write_episode, Episode, EpisodeMetadata, ACTION, IMAGES_TOP, QPOS};
use host_harness::sim::env::RenderSettings;

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hh-dataset-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn episode(t: usize, h: usize, w: usize, metadata: bool) -> Episode {
    let row = |k: usize| std::array::from_fn(|i| (k * 14 + i) as f32 * 0.001 - 0.1);
    Episode {
        qpos: (0..t).map(row).collect(),
        qvel: (0..t).map(|k| row(k + 1000)).collect(),
        action: (0..t).map(|k| row(k + 2000)).collect(),
        height: h,
        width: w,
        images: (0..t * h * w * 3).map(|i| (i * 7 % 251) as u8).collect(),
        metadata: metadata.then(|| EpisodeMetadata {
            task_id: "sim_transfer_cube_human".into(),
            seed: 42,
            demo_source: "human-proxy".into(),
            render: RenderSettings { height: h, width: w, shadows: false, msaa_samples: 4 },
            weld_torquescale: 5.0,
            generator_params: r#"{"timing_jitter":0.2}"#.into(),
            max_reward: 4,
            held_success: true,
            tracking_iterations: Some(2),
        }),
    }
}

fn err_of(path: &Path) -> String {
    format!("{:#}", read_episode(path, None).expect_err("the bad file should be rejected"))
}

#[test]
fn write_read_round_trip() {
    let dir = temp_dir("roundtrip");
    for compress in [false, true] {
        let path = dir.join(format!("episode_{}.hdf5", compress as u8));
        let ep = episode(6, 12, 16, true);
        write_episode(&path, &ep, compress).unwrap_or_else(|e| panic!("{e:#}"));
        assert_eq!(read_episode(&path, None).unwrap(), ep);
        let names: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert!(names.iter().all(|n| !n.to_string_lossy().ends_with(".partial")), "temporary file left: {names:?}");
        let file = hdf5::File::open(&path).unwrap();
        assert!(file.attr("sim").unwrap().read_scalar::<bool>().unwrap());
        assert_eq!(file.dataset(IMAGES_TOP).unwrap().shape(), vec![6, 12, 16, 3]);
    }
}

#[test]
fn inconsistent_episode_is_not_written() {
    let dir = temp_dir("inconsistent");
    let path = dir.join("episode_0.hdf5");
    let mut ep = episode(4, 8, 8, false);
    ep.action.pop();
    let e = write_episode(&path, &ep, false).unwrap_err().to_string();
    assert!(e.contains("qpos, qvel and action lengths differ"), "{e}");
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0, "nothing may be left behind");
}

#[test]
fn act_size_files_without_metadata_are_resized_on_load() {
    let dir = temp_dir("resize");
    let path = dir.join("episode_0.hdf5");
    let mut ep = episode(2, 480, 640, false);
    // A uniform top-left quarter keeps its colour through the box filter.
    for t in 0..2 {
        for y in 0..240 {
            for x in 0..320 {
                let p = ((t * 480 + y) * 640 + x) * 3;
                ep.images[p..p + 3].copy_from_slice(&[200, 10, 30]);
            }
        }
    }
    write_episode(&path, &ep, false).unwrap();
    let small = read_episode(&path, Some((120, 160))).unwrap();
    assert!(small.metadata.is_none());
    assert_eq!((small.height, small.width, small.images.len()), (120, 160, 2 * 120 * 160 * 3));
    assert_eq!(&small.frame(1)[..3], &[200, 10, 30]);
    assert_eq!(small.qpos, ep.qpos);
}

/// Writes a file with the given datasets: (path, shape, f64 values or u8 images).
fn write_raw_file(path: &Path, qpos_shape: [usize; 2], qpos_f64: bool, with_action: bool, image_f32: bool) {
    let file = hdf5::File::create(path).unwrap();
    let obs = file.create_group("observations").unwrap();
    let images = obs.create_group("images").unwrap();
    let n = qpos_shape[0] * qpos_shape[1];
    if qpos_f64 {
        let v: Vec<f64> = (0..n).map(|i| i as f64).collect();
        obs.new_dataset::<f64>().shape(qpos_shape).create("qpos").unwrap().write_raw(&v).unwrap();
    } else {
        let v: Vec<i32> = (0..n as i32).collect();
        obs.new_dataset::<i32>().shape(qpos_shape).create("qpos").unwrap().write_raw(&v).unwrap();
    }
    let rows = vec![0.5f64; 3 * 14];
    obs.new_dataset::<f64>().shape([3, 14]).create("qvel").unwrap().write_raw(&rows).unwrap();
    if with_action {
        file.new_dataset::<f64>().shape([3, 14]).create("action").unwrap().write_raw(&rows).unwrap();
    }
    if image_f32 {
        let v = vec![0.0f32; 3 * 4 * 4 * 3];
        images.new_dataset::<f32>().shape([3, 4, 4, 3]).create("top").unwrap().write_raw(&v).unwrap();
    } else {
        let v = vec![9u8; 3 * 4 * 4 * 3];
        images.new_dataset::<u8>().shape([3, 4, 4, 3]).create("top").unwrap().write_raw(&v).unwrap();
    }
}

#[test]
fn float64_files_are_accepted() {
    let dir = temp_dir("f64");
    let path = dir.join("episode_0.hdf5");
    write_raw_file(&path, [3, 14], true, true, false);
    let ep = read_episode(&path, None).unwrap_or_else(|e| panic!("{e:#}"));
    assert_eq!(ep.qpos[1][0], 14.0);
    assert_eq!(ep.action[2][13], 0.5);
}

#[test]
fn missing_dataset_is_named() {
    let dir = temp_dir("missing");
    let path = dir.join("episode_0.hdf5");
    write_raw_file(&path, [3, 14], true, false, false);
    let err = err_of(&path);
    assert!(err.contains("episode_0.hdf5") && err.contains("missing dataset") && err.contains(ACTION), "{err}");
}

#[test]
fn wrong_shape_is_named() {
    let dir = temp_dir("shape");
    let path = dir.join("episode_0.hdf5");
    write_raw_file(&path, [3, 13], true, true, false);
    let err = err_of(&path);
    assert!(err.contains("episode_0.hdf5") && err.contains(QPOS) && err.contains("[3, 13]"), "{err}");
}

#[test]
fn wrong_length_across_datasets_is_named() {
    let dir = temp_dir("length");
    let path = dir.join("episode_0.hdf5");
    write_raw_file(&path, [5, 14], true, true, false);
    let err = err_of(&path);
    assert!(err.contains(QPOS) && err.contains("5 steps"), "{err}");
}

#[test]
fn wrong_dtype_is_named() {
    let dir = temp_dir("dtype");
    let ints = dir.join("episode_0.hdf5");
    write_raw_file(&ints, [3, 14], false, true, false);
    let err = err_of(&ints);
    assert!(err.contains("episode_0.hdf5") && err.contains(QPOS) && err.contains("float32 or float64"), "{err}");
    let float_images = dir.join("episode_1.hdf5");
    write_raw_file(&float_images, [3, 14], true, true, true);
    let err = err_of(&float_images);
    assert!(err.contains("episode_1.hdf5") && err.contains(IMAGES_TOP) && err.contains("uint8"), "{err}");
}

#[test]
fn truncated_file_is_reported() {
    let dir = temp_dir("truncated");
    let path = dir.join("episode_0.hdf5");
    write_episode(&path, &episode(20, 32, 32, true), false).unwrap();
    let len = std::fs::metadata(&path).unwrap().len();
    let f = std::fs::OpenOptions::new().write(true).open(&path).unwrap();
    f.set_len(len / 2).unwrap();
    drop(f);
    let err = err_of(&path);
    assert!(err.contains("episode_0.hdf5"), "{err}");
    assert!(err.contains("truncated"), "{err}");
    let missing = err_of(&dir.join("episode_9.hdf5"));
    assert!(missing.contains("episode_9.hdf5"), "{missing}");
}

#[test]
fn replay_gif_holds_every_frame_at_real_time() {
    let dir = temp_dir("gif");
    let path = dir.join("replay.gif");
    let (h, w) = (12, 16);
    // Three solid frames: red, green, blue.
    let frames: Vec<Vec<u8>> = [[255u8, 0, 0], [0, 255, 0], [0, 0, 255]]
        .iter()
        .map(|c| c.iter().copied().cycle().take(h * w * 3).collect())
        .collect();
    let refs: Vec<&[u8]> = frames.iter().map(Vec::as_slice).collect();
    host_harness::sim::image::write_gif(&path, &refs, h, w, 40).unwrap();

    let mut options = gif::DecodeOptions::new();
    options.set_color_output(gif::ColorOutput::RGBA);
    let mut decoder = options.read_info(std::fs::File::open(&path).unwrap()).unwrap();
    assert_eq!((decoder.width() as usize, decoder.height() as usize), (w, h));
    let mut seen = Vec::new();
    while let Some(frame) = decoder.read_next_frame().unwrap() {
        assert_eq!(frame.delay, 4, "40 ms is 4 hundredths");
        seen.push([frame.buffer[0], frame.buffer[1], frame.buffer[2]]);
    }
    assert_eq!(seen.len(), 3);
    for (got, want) in seen.iter().zip([[255u8, 0, 0], [0, 255, 0], [0, 0, 255]]) {
        assert!(got.iter().zip(want).all(|(g, w)| g.abs_diff(w) <= 8), "colour {got:?} is not {want:?}");
    }
    let bad = host_harness::sim::image::write_gif(&dir.join("bad.gif"), &[&[0u8; 5]], h, w, 20);
    assert!(format!("{:#}", bad.unwrap_err()).contains("frame 0"));
}
