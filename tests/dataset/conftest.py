"""Fixtures for the dataset job's tests: tiny configs on a few of scikit-image's bundled images."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

# Ray 2.60 clusters use token authentication, and Ray reads RAY_AUTH_MODE once, when it is first
# imported: a test process that joins a cluster (test_ray_cluster.py) must have it from the start.
os.environ.setdefault("RAY_AUTH_MODE", "token")

SKIMAGE_DATA = Path(__import__("skimage.data").data.__file__).parent


def write_config(path: Path, *, sources, out, method="analytic", width=32, height=24, repeats=1, seed=2019,
                 split=(0.5, 0.25, 0.25), split_seed=7, variations=True, extra_defines=None, scenes=None,
                 spp=1, lens="ideal", psf=True) -> Path:
    """Write a dataset TOML config and return its path."""
    defines = {**({"psf_sigma_px": "1.0"} if method == "analytic" else {}), **(extra_defines or {})}
    src = ", ".join(f'"{s}"' for s in sources)
    scn = ", ".join(f'"{s}"' for s in (scenes or ["scenes/lcd.xml"]))
    var = ("shift_mm = 4.0\nrotation_deg = 1.0\ndistance_mm = 10.0\nexposure_stops = 0.5\n"
           "iso_choices = [100, 200]\ncrop_scale = [0.7, 1.0]\n") if variations else ""
    text = f"""
[job]
output = "{out}"
seed = {seed}
repeats = {repeats}

[sources]
images = [{src}]
min_size_px = 8

[render]
method = "{method}"
scenes = [{scn}]
lenses = ["{lens}"]
spp = {spp}
film_width_px = {width}
film_height_px = {height}
defines = {{ {", ".join(f'{k} = "{v}"' for k, v in defines.items())} }}
{"" if psf else "psf = false"}

[sensor]
exposure_s = 0.0333
iso = 100

[variations]
{var}
[split]
train = {split[0]}
val = {split[1]}
test = {split[2]}
seed = {split_seed}
"""
    path.write_text(text)
    return path


@pytest.fixture
def image_dir(tmp_path) -> Path:
    """Four colour images from scikit-image's bundle, downsampled to 128 px to keep tests fast."""
    import imageio.v3 as iio

    d = tmp_path / "images"
    d.mkdir()
    for name in ("astronaut.png", "chelsea.png", "coffee.png", "rocket.jpg"):
        img = iio.imread(SKIMAGE_DATA / name)[::4, ::4]
        iio.imwrite(d / (Path(name).stem + ".png"), np.ascontiguousarray(img))
    return d


@pytest.fixture
def bad_image_dir(image_dir) -> Path:
    """The good images plus a corrupt PNG (truncated after 120 bytes) and a 1x1 RGB PNG."""
    import imageio.v3 as iio

    data = (image_dir / "chelsea.png").read_bytes()
    (image_dir / "corrupt.png").write_bytes(data[:120])
    iio.imwrite(image_dir / "tiny.png", np.full((1, 1, 3), 200, np.uint8))
    return image_dir
