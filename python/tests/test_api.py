"""The Python API's contract: versions, images and their metadata, clear
errors for bad input, the trigger and the ensembling buffer."""

import json
import subprocess
import sys

import numpy as np
import pytest

import ksel

IMAGE = "weights/selector/sim_transfer_cube_human.f32.ksel"


def test_versions_follow_the_workspace_and_the_cli_prints_them(root):
    cargo = (root / "Cargo.toml").read_text()
    assert f'version = "{ksel.__version__}"' in cargo
    out = subprocess.run(
        [sys.executable, "-m", "ksel", "--version"], capture_output=True, text=True, check=True
    ).stdout
    assert out.strip() == (
        f"ksel {ksel.__version__} (image format {ksel.FORMAT_VERSION}, link {ksel.LINK_VERSION})"
    )


def test_an_image_reports_its_header_profile_and_provenance(root):
    image = ksel.Image.load(root / IMAGE)
    assert image.kind == "f32"
    assert image.candidates == [1, 30, 50, 70, 90, 100]
    assert (image.input_dim, image.chunk_len) == (image.encoder_dim, 100)
    assert image.profile == {"execution": "plain", "features": "encoder"}
    # Shipped images are version 4: they name their task and ACT.
    manifest = json.loads((root / "weights/manifest.json").read_text())
    act = next(
        f["sha256"]
        for f in manifest["files"]
        if f["path"] == "act/sim_transfer_cube_human/model.safetensors"
    )
    assert image.provenance == {"task": "sim_transfer_cube_human", "act_sha256": act}
    assert ksel.Image.from_bytes(image.to_bytes()).candidates == image.candidates
    q8 = ksel.Image.load(root / "weights/selector/sim_insertion_human.te.q8.ksel")
    assert q8.kind == "q8"
    assert q8.profile["execution"] == "ensembled"


def test_each_decoder_error_is_its_own_exception(root, tmp_path):
    good = (root / IMAGE).read_bytes()
    with pytest.raises(ksel.BadMagic) as bad_magic:
        ksel.Image.from_bytes(b"XXXX" + good[4:])
    assert bad_magic.value.code == 2 and isinstance(bad_magic.value, ksel.KselError)
    with pytest.raises(ksel.LengthMismatch):
        ksel.Image.from_bytes(good[: len(good) // 2])
    with pytest.raises(ksel.Truncated):
        ksel.Image.from_bytes(good[:8])
    flipped = bytearray(good)
    flipped[len(good) // 2] ^= 0x40
    with pytest.raises(ksel.CrcMismatch, match="is not a valid .ksel image"):
        ksel.Image.from_bytes(bytes(flipped))
    with pytest.raises(OSError, match="cannot read the image"):
        ksel.Image.load(tmp_path / "missing.ksel")
    assert ksel.ERRORS["CrcMismatch"] is ksel.CrcMismatch
    assert len(ksel.ERRORS) == max(e.code for e in ksel.ERRORS.values())


def test_bad_shapes_dtypes_and_nan_raise_and_never_crash(root):
    image = ksel.Image.load(root / IMAGE)
    x = np.zeros(image.input_dim, np.float32)
    with pytest.raises(TypeError, match="must be float32, not float64"):
        image.decide(x.astype(np.float64))
    with pytest.raises(TypeError, match="numpy.ndarray of float32, not list"):
        image.decide([0.0] * image.input_dim)
    with pytest.raises(ValueError, match="1 dimension"):
        image.decide(x.reshape(2, -1))
    with pytest.raises(ksel.InputLength):
        image.decide(x[:10])
    x[3] = np.nan
    with pytest.raises(ksel.NonFiniteInput, match="feature 3"):
        image.decide(x)
    # A strided (non-contiguous) view is read as its values.
    wide = np.zeros(2 * image.input_dim, np.float32)
    assert image.decide(wide[::2]).k == image.decide(np.zeros(image.input_dim, np.float32)).k
    with pytest.raises(ValueError, match=r"shape \(K, 14\)"):
        ksel.Ensemble().push(0, np.zeros((3, 13), np.float32))


def test_the_trigger_fires_when_the_joints_leave_the_plan():
    trigger = ksel.StaleTrigger(0.05, min_steps=2)
    trigger.start_chunk()
    sent = np.zeros(14, np.float32)
    assert not trigger.step(sent, sent - np.float32(0.02))
    assert not trigger.step(sent, sent - np.float32(0.02))
    blocked = sent - np.float32(0.02)
    blocked[4] -= np.float32(0.1)
    assert trigger.step(sent, blocked)
    with pytest.raises(ksel.InvalidTriggerThreshold):
        ksel.StaleTrigger(float("nan"))


def test_the_ensemble_averages_the_chunks_covering_a_step():
    buffer = ksel.Ensemble(capacity=4)
    buffer.push(0, np.zeros((10, 14), np.float32))
    buffer.push(2, np.ones((10, 14), np.float32))
    assert (buffer.covering(3), len(buffer)) == (2, 2)
    w_old, w_new = 1.0, np.exp(-ksel.ACT_DECAY)
    assert buffer.target(3)[0] == pytest.approx(w_new / (w_old + w_new), rel=1e-6)
    assert buffer.target(11)[0] == 1.0
    with pytest.raises(ksel.StepNotCovered):
        buffer.target(12)
    with pytest.raises(ksel.EnsembleCapacity):
        ksel.Ensemble(capacity=ksel.Ensemble.MAX_CAPACITY + 1)


def test_the_executor_asks_ahead_under_latency_and_refuses_bad_chunks(root):
    image = ksel.Image.load(root / IMAGE)
    ex = ksel.Executor(image, latency_steps=3)
    assert ex.wants_chunk == 0 and ex.boot["mode"] == "adaptive"
    feats = np.zeros(image.encoder_dim, np.float32)
    bad = np.zeros((100, 14), np.float32)
    bad[5, 2] = np.inf
    with pytest.raises(ksel.NonFiniteInput, match="rejected the chunk"):
        ex.chunk(bad, feats, first_of_episode=True)
    assert ex.wants_chunk == 0, "a rejected chunk changes nothing"
    decision, step = ex.chunk(np.zeros((100, 14), np.float32), feats, first_of_episode=True)
    assert step.index == 3 and step.target.shape == (14,)
    ticks = [ex.tick() for _ in range(decision.k)]
    asked = [s for s in ticks if s.need_chunk]
    assert len(asked) == 1 and all(s.target is not None for s in ticks)
    with pytest.raises(RuntimeError, match="no target has run yet"):
        ksel.Executor(image).tick()
    with pytest.raises(ksel.LatencyTooLong):
        ksel.Executor(latency_steps=100)
