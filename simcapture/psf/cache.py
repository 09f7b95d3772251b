"""PSF-map cache: a traced :class:`~simcapture.psf.maps.PSFMap` stored under a hash of all its inputs.

A fast-path set-up traces the same PSF maps (pilot and band map) for every process that renders the
same lens, focus, display distance, bands and settings; the trace takes seconds to minutes. The cache
keeps each map as ``<key>.npz`` (the map's arrays; its scalar fields and ``info`` as JSON inside),
written atomically (:func:`simcapture.io.atomic_path`), and returns it when the key matches.

The key (SHA-256) covers everything the map depends on:

- the lens (its full ``repr``: every surface, sag coefficient, material, aperture and the stop);
- the tracer (its kind and settings, e.g. the mesh tessellation tolerance, interface limit and
  exit-aperture disc of :class:`~simcapture.psf.mitsuba_trace.MitsubaMeshTracer`);
- every argument of :func:`~simcapture.psf.maps.compute_psf_map` (film plane, display distance, field
  heights, wavelengths, rays, seed, reference ...), floats by their exact ``repr``;
- the source code of the modules that compute a map (:data:`CODE_FILES`): a change of the tracing
  code invalidates every entry, so a stale map is never reused.

Where: ``-D psf_cache=DIR`` (``auto``: ``$SIMCAPTURE_PSF_CACHE`` or ``~/.cache/simcapture/psf``;
``none``: off). A dataset job points it at ``OUT/psf/maps``.
"""

from __future__ import annotations

import dataclasses
import io as _io
import json
import os
from functools import lru_cache
from pathlib import Path

import numpy as np

from simcapture.io import sha256_json

__all__ = ["CODE_FILES", "OPERATOR_CODE_FILES", "default_cache_dir", "resolve_cache_dir", "map_key", "psf_map_key",
           "load_map", "save_map", "cached_psf_map", "operator_key", "save_operators", "load_operators"]

#: modules (relative to the ``simcapture`` package) whose source is part of every key
CODE_FILES = ("psf/maps.py", "psf/mitsuba_trace.py", "optics/trace.py", "optics/trace_drjit.py", "optics/mesh.py",
              "optics/surfaces.py", "optics/fresnel.py", "optics/materials.py", "optics/lens.py",
              "optics/diffractive.py", "optics/presets.py")

#: modules whose source is part of every prepared-operator key (:func:`operator_key`), besides :data:`CODE_FILES`
OPERATOR_CODE_FILES = ("psf/fast.py", "psf/svconv.py", "psf/cache.py")

#: environment variable naming the cache folder of ``psf_cache=auto``
ENV_VAR = "SIMCAPTURE_PSF_CACHE"


def default_cache_dir() -> Path:
    """``$SIMCAPTURE_PSF_CACHE``, else ``$XDG_CACHE_HOME/simcapture/psf`` (``~/.cache/simcapture/psf``)."""
    env = os.environ.get(ENV_VAR)
    if env:
        return Path(env)
    from simcapture.io import cache_root

    return cache_root() / "psf"


def resolve_cache_dir(value) -> Path | None:
    """The cache folder of a ``psf_cache`` value: ``auto`` / ``None`` -> :func:`default_cache_dir`, ``none`` ->
    no cache, anything else a folder."""
    v = "auto" if value is None else str(value).strip()
    if v == "none":
        return None
    return default_cache_dir() if v == "auto" else Path(v)


@lru_cache(maxsize=4)
def _code_hash(files: tuple[str, ...] = CODE_FILES) -> str:
    from simcapture.io import source_hash

    return source_hash(files)


def _canon(v):
    """A JSON-able, exact canonical form (floats by repr, arrays by dtype, shape and values)."""
    if isinstance(v, np.ndarray):
        return {"dtype": str(v.dtype), "shape": list(v.shape), "data": [_canon(x) for x in v.ravel().tolist()]}
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (list, tuple)):
        return [_canon(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _canon(x) for k, x in sorted(v.items())}
    if v is None or isinstance(v, str):
        return v
    return repr(v)


def map_key(lens, tracer_desc, **kwargs) -> str:
    """SHA-256 key of a PSF map: lens, tracer description, :func:`compute_psf_map` arguments, code."""
    doc = {"lens": repr(lens), "tracer": _canon(tracer_desc), "args": _canon(kwargs), "code": _code_hash(),
           "format": 1}
    return sha256_json(doc)


def psf_map_key(lens, tracer_desc, **kwargs) -> str:
    """:func:`map_key` of the arguments of :func:`cached_psf_map` (the tracer objects themselves are described by
    ``tracer_desc``)."""
    return map_key(lens, tracer_desc, **{k: v for k, v in kwargs.items() if k not in ("tracer", "chief_tracer")})


def save_map(path, m) -> None:
    """Write a :class:`PSFMap` to ``path`` (``.npz``) atomically."""
    from simcapture.io import atomic_path

    arrays, scalars = {}, {}
    for f in dataclasses.fields(m):
        v = getattr(m, f.name)
        if isinstance(v, np.ndarray):
            arrays[f.name] = v
        else:
            scalars[f.name] = v
    meta = json.dumps(scalars, default=lambda o: o.tolist() if hasattr(o, "tolist") else repr(o))
    buf = _io.BytesIO()
    np.savez(buf, __meta__=np.frombuffer(meta.encode(), dtype=np.uint8), **arrays)
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(buf.getvalue())


def load_map(path):
    """Read a :class:`PSFMap` written by :func:`save_map`."""
    from simcapture.psf.maps import PSFMap

    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(bytes(z["__meta__"]).decode())
        arrays = {k: z[k] for k in z.files if k != "__meta__"}
    names = {f.name for f in dataclasses.fields(PSFMap)}
    missing = names - set(meta) - set(arrays)
    if missing:
        raise ValueError(f"PSF-map cache file {str(path)!r} lacks fields {sorted(missing)}")
    return PSFMap(**{k: v for k, v in {**meta, **arrays}.items() if k in names})


def cached_psf_map(cache_dir, lens, tracer_desc, **kwargs):
    """:func:`~simcapture.psf.maps.compute_psf_map` through the cache; returns ``(map, hit)``.

    ``cache_dir`` None: no cache (always traced, ``hit`` False). An unreadable entry is traced again
    and replaced.
    """
    from simcapture.psf.maps import compute_psf_map

    if cache_dir is None:
        return compute_psf_map(lens, **kwargs), False
    key = psf_map_key(lens, tracer_desc, **kwargs)
    path = Path(cache_dir) / f"{key}.npz"
    if path.exists():
        try:
            return load_map(path), True
        except (OSError, ValueError, KeyError):
            pass
    m = compute_psf_map(lens, **kwargs)
    save_map(path, m)
    return m, False


# ------------------------------------------------------------------------------------------------
# Prepared fast-path operators (the eigen-PSFs, node coefficients and node kernels of every band)


def operator_key(map_key_: str, **kwargs) -> str:
    """SHA-256 key of the prepared operators built from the PSF map of key ``map_key_``.

    ``kwargs``: everything else they depend on (the fast settings, film grid, kernel support, padding ...);
    the source of :data:`CODE_FILES` and :data:`OPERATOR_CODE_FILES` is part of the key.
    """
    doc = {"map": map_key_, "args": _canon(kwargs), "code": _code_hash(CODE_FILES + OPERATOR_CODE_FILES),
           "format": 2}
    return sha256_json(doc)


def _flatten_operator(op, prefix: str, arrays: dict) -> dict:
    """The arrays of a :class:`~simcapture.psf.svconv.SplitSVPSF` / ``LowRankSVPSF`` into ``arrays`` (names under
    ``prefix``); returns its JSON description."""
    from simcapture.psf.svconv import PolarWeights, SplitSVPSF

    if isinstance(op, SplitSVPSF):
        return {"type": "split", "factor": int(op.factor), "shape": list(op.shape),
                "core": _flatten_operator(op.core, prefix + "c.", arrays),
                "tail": None if op.tail is None else _flatten_operator(op.tail, prefix + "t.", arrays)}
    if not isinstance(op.weights, PolarWeights):
        raise TypeError(f"only operators on PolarWeights are cached, got {type(op.weights).__name__}")
    nodes = op.weights.nodes
    for name in ("ring_radii_px", "sectors", "ring_of_node", "angle_of_node"):
        arrays[prefix + name] = getattr(nodes, name)
    arrays[prefix + "eigen_psfs"] = op.eigen_psfs
    arrays[prefix + "node_coeffs"] = op.node_coeffs
    if op.node_kernels is not None:
        arrays[prefix + "node_kernels"] = op.node_kernels
    return {"type": "lowrank", "shape": list(op.weights.shape), "center_px": list(op.weights.center_px),
            "rel_residual": float(op.rel_residual), "n_nodes": int(op.n_nodes), "info": op.info,
            "node_kernels": op.node_kernels is not None, "node_exact": bool(op.node_exact),
            "tile_px": None if op.tile_px is None else int(op.tile_px)}


def _build_operator(desc: dict, prefix: str, z):
    from simcapture.psf.svconv import LowRankSVPSF, PolarNodes, PolarWeights, SplitSVPSF

    if desc["type"] == "split":
        tail = None if desc["tail"] is None else _build_operator(desc["tail"], prefix + "t.", z)
        return SplitSVPSF(_build_operator(desc["core"], prefix + "c.", z), tail, desc["factor"], tuple(desc["shape"]))
    nodes = PolarNodes(*(z[prefix + name] for name in ("ring_radii_px", "sectors", "ring_of_node", "angle_of_node")))
    weights = PolarWeights(nodes, tuple(desc["shape"]), tuple(desc["center_px"]))
    return LowRankSVPSF(z[prefix + "eigen_psfs"], z[prefix + "node_coeffs"], weights, desc["rel_residual"],
                        desc["n_nodes"], info=desc["info"],
                        node_kernels=z[prefix + "node_kernels"] if desc["node_kernels"] else None,
                        node_exact=desc["node_exact"], tile_px=desc["tile_px"])


def save_operators(path, operators, extra_arrays: dict, meta: dict) -> None:
    """Write the per-band operators, ``extra_arrays`` (e.g. the captured energies) and JSON ``meta`` to ``path``
    (``.npz``, uncompressed, atomically)."""
    from simcapture.io import atomic_path

    arrays = {f"x.{k}": np.asarray(v) for k, v in extra_arrays.items()}
    descs = [_flatten_operator(op, f"b{i}.", arrays) for i, op in enumerate(operators)]
    doc = json.dumps({"operators": descs, "meta": meta, "extra": sorted(extra_arrays)})
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, __meta__=np.frombuffer(doc.encode(), dtype=np.uint8), **arrays)


def load_operators(path):
    """``(operators, extra_arrays, meta)`` written by :func:`save_operators`."""
    with np.load(path, allow_pickle=False) as z:
        doc = json.loads(bytes(z["__meta__"]).decode())
        ops = [_build_operator(d, f"b{i}.", z) for i, d in enumerate(doc["operators"])]
        extra = {k: z[f"x.{k}"] for k in doc["extra"]}
    return ops, extra, doc["meta"]
