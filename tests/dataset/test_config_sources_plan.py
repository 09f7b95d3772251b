"""Config parsing, source checks, crop geometry, deterministic splits and per-sample variations."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from simcapture.dataset.config import ConfigError, config_from_dict, content_sha256, load_config
from simcapture.dataset.plan import assign_splits, draw_variations, plan_samples
from simcapture.dataset.sources import SourceError, crop_box, decode_source, discover_sources, skimage_colour_images

from .conftest import write_config


class TestConfig:
    def test_unknown_key_names_table_and_valid_keys(self):
        with pytest.raises(ConfigError, match=r"\[render\]: unknown key\(s\) \['sppp'\].*valid keys"):
            config_from_dict({"render": {"sppp": 4}})

    def test_bad_values_name_the_field(self):
        with pytest.raises(ConfigError, match=r"render.method: got 'raytrace'"):
            config_from_dict({"render": {"method": "raytrace"}})
        with pytest.raises(ConfigError, match=r"split: .*sum to 1"):
            config_from_dict({"split": {"train": 0.9, "val": 0.2, "test": 0.1}})
        with pytest.raises(ConfigError, match=r"render.spp: got 'many', expected an integer"):
            config_from_dict({"render": {"spp": "many"}})
        with pytest.raises(ConfigError, match=r"variations.crop_scale"):
            config_from_dict({"variations": {"crop_scale": [0.8, 0.5]}})

    def test_output_folder_is_not_content(self, tmp_path):
        a = load_config(write_config(tmp_path / "a.toml", sources=["skimage"], out="x"))
        b = load_config(write_config(tmp_path / "b.toml", sources=["skimage"], out="y"))
        c = load_config(write_config(tmp_path / "c.toml", sources=["skimage"], out="x", seed=1))
        assert content_sha256(a) == content_sha256(b) != content_sha256(c)

    def test_invalid_toml(self, tmp_path):
        p = tmp_path / "bad.toml"
        p.write_text("[job\nseed = 1")
        with pytest.raises(ConfigError, match="not valid TOML"):
            load_config(p)


class TestSources:
    def test_skimage_default_is_colour_only(self):
        files = skimage_colour_images()
        names = {p.name for p in files}
        assert {"astronaut.png", "chelsea.png", "coffee.png", "rocket.jpg"} <= names
        assert not names & {"camera.png", "moon.png", "coins.png", "page.png"}   # grayscale ones
        for p in files:
            assert decode_source(p.read_bytes(), str(p), min_size_px=16).shape[2] == 3

    def test_bad_sources_give_reasons(self, bad_image_dir):
        import imageio.v3 as iio

        with pytest.raises(SourceError, match="cannot decode image .*corrupt"):
            decode_source((bad_image_dir / "corrupt.png").read_bytes(), "corrupt.png", min_size_px=8)
        with pytest.raises(SourceError, match=r"too small: .* 1x1 px"):
            decode_source((bad_image_dir / "tiny.png").read_bytes(), "tiny.png", min_size_px=8)
        iio.imwrite(bad_image_dir / "gray.png", np.zeros((20, 20), np.uint8))
        with pytest.raises(SourceError, match="wrong mode: .*grayscale"):
            decode_source((bad_image_dir / "gray.png").read_bytes(), "gray.png", min_size_px=8)
        rgba = np.full((20, 20, 4), 255, np.uint8)
        rgba[0, 0, 3] = 10
        iio.imwrite(bad_image_dir / "alpha.png", rgba)
        with pytest.raises(SourceError, match="wrong mode: .*transparent"):
            decode_source((bad_image_dir / "alpha.png").read_bytes(), "alpha.png", min_size_px=8)
        rgba[0, 0, 3] = 255                      # opaque RGBA: accepted, alpha dropped
        iio.imwrite(bad_image_dir / "opaque.png", rgba)
        assert decode_source((bad_image_dir / "opaque.png").read_bytes(), "opaque.png", min_size_px=8).shape == (20, 20, 3)

    def test_discover_folder_glob_and_errors(self, image_dir):
        assert [p.path for p in discover_sources([str(image_dir)])] == sorted(str(p) for p in image_dir.iterdir())
        assert len(discover_sources([str(image_dir / "c*.png")])) == 2    # chelsea, coffee
        with pytest.raises(ValueError, match="matches no file"):
            discover_sources([str(image_dir / "*.tiff")])
        with pytest.raises(ValueError, match="is not a file, a folder"):
            discover_sources([str(image_dir / "nope.png")])

    @pytest.mark.parametrize("shape,aspect", [((512, 512), 1.5), ((300, 800), 1.5), ((100, 150), 1.5), ((400, 300), 0.75)])
    def test_crop_box_keeps_aspect_and_bounds(self, shape, aspect):
        h, w = shape
        x0, y0, cw, ch = crop_box(shape, aspect, 1.0, 0.5, 0.5)
        assert cw == w or ch == h                          # largest crop touches two sides
        assert abs(cw / ch - aspect) < 2.0 / min(cw, ch)
        for u, v in ((0, 0), (1, 1)):
            x0, y0, cw2, ch2 = crop_box(shape, aspect, 0.5, u, v)
            assert 0 <= x0 and x0 + cw2 <= w and 0 <= y0 and y0 + ch2 <= h
            assert abs(cw2 - 0.5 * cw) <= 1
        assert crop_box(shape, aspect, 0.5, 1, 1)[0] == w - crop_box(shape, aspect, 0.5, 1, 1)[2]


class TestSplits:
    keys = [f"{i:064x}" for i in range(40)]

    def test_deterministic_exact_counts_and_seeded(self):
        a = assign_splits(self.keys, 0.7, 0.2, 0.1, seed=3)
        assert a == assign_splits(list(reversed(self.keys)), 0.7, 0.2, 0.1, seed=3)   # order-independent
        counts = {s: sum(v == s for v in a.values()) for s in ("train", "val", "test")}
        assert counts == {"train": 28, "val": 8, "test": 4}
        b = assign_splits(self.keys, 0.7, 0.2, 0.1, seed=4)
        assert a != b and sorted(a.values()) == sorted(b.values())

    def test_one_source_never_in_two_splits(self, tmp_path, image_dir):
        cfg = load_config(write_config(tmp_path / "c.toml", sources=[str(image_dir)], out="o", repeats=3,
                                       split=(0.5, 0.25, 0.25)))
        specs = plan_samples(cfg, discover_sources(cfg.sources.images))
        assert len(specs) == 12
        by_source = {}
        for s in specs:
            by_source.setdefault(s.source["sha256"], set()).add(s.split)
        assert all(len(v) == 1 for v in by_source.values())
        assert sorted(next(iter(v)) for v in by_source.values()) == ["test", "train", "train", "val"]


class TestVariations:
    def test_keyed_by_sample_id_only(self, tmp_path, image_dir):
        cfg = load_config(write_config(tmp_path / "c.toml", sources=[str(image_dir)], out="o", repeats=2))
        a = draw_variations(cfg, "000003-chelsea")
        assert a == draw_variations(cfg, "000003-chelsea")
        assert a != draw_variations(cfg, "000004-chelsea")
        other_seed = dataclasses.replace(cfg, job=dataclasses.replace(cfg.job, seed=cfg.job.seed + 1))
        assert a != draw_variations(other_seed, "000003-chelsea")
        # switching a variation off leaves the other draws unchanged
        no_rot = dataclasses.replace(cfg, variations=dataclasses.replace(cfg.variations, rotation_deg=0.0))
        b = draw_variations(no_rot, "000003-chelsea")
        assert b[0]["display_rotation_deg"] == 0.0
        assert b[0]["display_shift_mm"] == a[0]["display_shift_mm"] and b[1] == a[1] and b[2] == a[2]

    def test_ranges(self, tmp_path, image_dir):
        cfg = load_config(write_config(tmp_path / "c.toml", sources=[str(image_dir)], out="o"))
        draws = [draw_variations(cfg, f"{i:06d}-x") for i in range(400)]
        shift = np.array([d[0]["display_shift_mm"] for d in draws])
        stops = np.log2([d[0]["exposure_s"] / 0.0333 for d in draws])
        assert np.abs(shift).max() <= 4.0 and np.abs(shift).max() > 3.8
        assert np.abs(stops).max() <= 0.5 + 1e-12 and abs(stops.mean()) < 0.06       # uniform in [-0.5, 0.5]
        assert {d[0]["iso"] for d in draws} == {100.0, 200.0}
        scales = np.array([d[1]["scale"] for d in draws])
        assert scales.min() >= 0.7 and scales.max() <= 1.0
        assert len({d[2] for d in draws}) == 400                                         # distinct seeds
