"""ksel against selector-core on the host, bit for bit: every shipped
image's decisions and logits, and the chunk executor's streamed targets."""

import numpy as np
import pytest
from streams import chunk, encoder, run_scenario

import ksel


def test_every_shipped_image_decides_as_selector_core(core, root):
    assert len(core["decisions"]) >= 12
    for entry in core["decisions"]:
        image = ksel.Image.load(root / entry["image"])
        for n, want in enumerate(entry["streams"]):
            rows = chunk(n, image.chunk_len) if image.profile["features"] != "encoder" else None
            got = image.decide_from(encoder(n, image.encoder_dim), rows)
            assert (got.k, got.index) == (want["k"], want["index"]), entry["image"]
            bits = got.logits.view(np.uint32).tolist()
            assert bits == want["logits_bits"], f"{entry['image']}, stream {n}"
            # The same through features() and decide().
            again = image.decide(image.features(encoder(n, image.encoder_dim), rows))
            assert again.logits.view(np.uint32).tolist() == bits


@pytest.mark.parametrize("index", range(8))
def test_the_executor_streams_what_selector_core_streams(core, root, index):
    spec = core["executor"][index]
    got = run_scenario(spec, root)
    assert got["ks"] == spec["ks"], spec["name"]
    assert got["starved"] == spec["starved"], spec["name"]
    assert got["digest"] == spec["digest"], spec["name"]
