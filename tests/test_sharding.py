"""Inputs sharded over devices on their batch axis (jax.sharding.NamedSharding): per-image fits,
batched prefiltering and irradiance give the unsharded numbers and keep the batch axis sharded;
a joint fit of sharded images sums its normal equations across devices (shard_map, psum) and
gives the unsharded numbers, replicated.

The device test runs in a subprocess with 4 CPU devices
(``XLA_FLAGS=--xla_force_host_platform_device_count=4``: the flag must be set before JAX starts).
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from invlight.prefiltering import prefilter

SCRIPT = textwrap.dedent(
    """
    import jax, numpy as np
    from jax.sharding import Mesh, NamedSharding, PartitionSpec
    import invlight as il
    from invlight.fit import fit_lighting
    from invlight.prefiltering import prefilter

    assert len(jax.devices()) == 4, jax.devices()
    mesh = Mesh(np.array(jax.devices()), ("batch",))
    sharded = NamedSharding(mesh, PartitionSpec("batch"))

    def on_batch_axis(array):
        return isinstance(array.sharding, NamedSharding) and array.sharding.spec[0] == "batch" \\
            and len(array.sharding.device_set) == 4

    rng = np.random.default_rng(0)
    normals = rng.normal(size=(8, 12, 12, 3)).astype(np.float32)
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    coeffs = rng.normal(scale=0.3, size=(8, 9, 3)).astype(np.float32)
    coeffs[:, 0] += 3.0
    images = np.stack([np.asarray(il.shade(c, n)) for c, n in zip(coeffs, normals)])

    # Per-image fits.
    result = fit_lighting(jax.device_put(images, sharded), jax.device_put(normals, sharded), per_image=True)
    plain = fit_lighting(images, normals, per_image=True)
    assert on_batch_axis(result.coeffs), result.coeffs.sharding
    np.testing.assert_allclose(np.asarray(result.coeffs), np.asarray(plain.coeffs), rtol=0, atol=1e-5)
    np.testing.assert_allclose(np.asarray(result.coeffs), coeffs, atol=1e-3)

    # Irradiance: one lighting on a batch of normal maps, and (vmap) one lighting per map.
    E = il.irradiance(coeffs[0], jax.device_put(normals, sharded))
    assert on_batch_axis(E), E.sharding
    np.testing.assert_allclose(np.asarray(E), np.asarray(il.irradiance(coeffs[0], normals)), rtol=1e-6, atol=1e-6)
    E = jax.vmap(il.irradiance)(jax.device_put(coeffs, sharded), jax.device_put(normals, sharded))
    assert on_batch_axis(E), E.sharding
    expected = np.stack([np.asarray(il.irradiance(c, n)) for c, n in zip(coeffs, normals)])
    np.testing.assert_allclose(np.asarray(E), expected, rtol=1e-6, atol=1e-6)

    # Prefiltering a batch of maps (separable lat-long and dense angular tables).
    for format, shape in (("latlong", (8, 16)), ("angular", (16, 16))):
        maps = rng.random((8,) + shape + (3,)).astype(np.float32)
        batch = prefilter(jax.device_put(maps, sharded), format=format)
        assert on_batch_axis(batch), batch.sharding
        single = np.stack([np.asarray(prefilter(m, format=format)) for m in maps])
        np.testing.assert_allclose(np.asarray(batch), single, rtol=1e-5, atol=1e-6)
    # A joint fit of images sharded over devices: per-device sums of the normal equations added
    # by psum (shard_map); the summed solver forced on these small images.
    from invlight.fit import FitThresholds, Selection, Solver
    summed = Solver(thresholds=FitThresholds(summed_pixels=0))
    joint_images = images + rng.normal(scale=0.01, size=images.shape).astype(np.float32)
    joint = fit_lighting(jax.device_put(joint_images, sharded), jax.device_put(normals, sharded), solver=summed)
    reference = fit_lighting(joint_images, normals, solver=summed)
    assert joint.coeffs.sharding.is_fully_replicated and len(joint.coeffs.sharding.device_set) == 4
    for name in ("coeffs", "standard_errors", "rms", "pixels_used", "condition_number"):
        np.testing.assert_allclose(np.asarray(getattr(joint, name)), np.asarray(getattr(reference, name)),
                                   rtol=2e-5, atol=1e-6, err_msg=name)
    # One shared normal map (replicated) and the clip level's second solve.
    one_view = np.asarray(il.shade(coeffs[0], normals[0])) + rng.normal(scale=0.01, size=(8,) + normals.shape[1:])
    one_view = one_view.astype(np.float32)
    clip = float(np.quantile(one_view, 0.9))
    joint = fit_lighting(jax.device_put(one_view, sharded), normals[0], solver=summed, select=Selection(clip_level=clip))
    reference = fit_lighting(one_view, normals[0], solver=summed, select=Selection(clip_level=clip))
    assert int(joint.pixels_used) == int(reference.pixels_used) < 8 * 144
    np.testing.assert_allclose(np.asarray(joint.coeffs), np.asarray(reference.coeffs), rtol=2e-5, atol=1e-5)
    print("sharded ok")
    """
)


def test_prefilter_of_a_batch_equals_each_map():
    rng = np.random.default_rng(1)
    maps = rng.random((3, 8, 16, 3)).astype(np.float32)
    batch = np.asarray(prefilter(maps, format="latlong", frame="rh01"))
    assert batch.shape == (3, 9, 3) and batch.dtype == np.float32
    for index, single in enumerate(maps):
        np.testing.assert_allclose(batch[index], np.asarray(prefilter(single, format="latlong", frame="rh01")),
                                   rtol=1e-6, atol=1e-7)
    maps[2, 3, 4] = np.nan
    with pytest.raises(ValueError, match=r"image\[2\]"):
        prefilter(maps, format="latlong")


@pytest.mark.slow
def test_sharded_inputs_give_unsharded_results_and_stay_sharded():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4",
               PYTHONPATH=str(Path(__file__).resolve().parents[1]), JAX_PLATFORMS="cpu")
    run = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    assert "sharded ok" in run.stdout
