"""Kernels against NumPy references: body-frame state and colour segmentation."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from newton_servo.kernels.body_state import compute_body_state
from newton_servo.kernels.cues import color_matches_target, matches_target, target_hue_deg


def quat_to_matrix(q):
    """xyzw quaternions (N, 4) -> rotation matrices (N, 3, 3)."""
    x, y, z, w = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def test_body_state_matches_numpy(device):
    rng = np.random.default_rng(0)
    n, bpw = 64, 2
    q = rng.normal(size=(n * bpw, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    p = rng.uniform(-3, 3, size=(n * bpw, 3))
    qd = rng.normal(size=(n * bpw, 6))
    body_q = wp.array(np.concatenate([p, q], 1), dtype=wp.transform, device=device)
    body_qd = wp.array(qd, dtype=wp.spatial_vector, device=device)
    mount = wp.transform(wp.vec3(0.06, 0.0, 0.0), wp.quat(0.5, -0.5, -0.5, 0.5))
    out = [wp.zeros(n, dtype=t, device=device) for t in (wp.vec3,) * 5 + (wp.transform,)]
    no_mask = wp.empty(0, dtype=wp.int32, device=device)
    wp.launch(compute_body_state, dim=n, inputs=[body_q, body_qd, bpw, 0, 1, mount, no_mask], outputs=out, device=device)
    R = quat_to_matrix(q[0::bpw])
    Rt = np.transpose(R, (0, 2, 1))
    v_b = np.einsum("nij,nj->ni", Rt, qd[0::bpw, :3])
    w_b = np.einsum("nij,nj->ni", Rt, qd[0::bpw, 3:])
    g_b = np.einsum("nij,j->ni", Rt, [0.0, 0.0, -1.0])
    t_b = np.einsum("nij,nj->ni", Rt, p[1::bpw] - p[0::bpw])
    cam_p = p[0::bpw] + np.einsum("nij,j->ni", R, [0.06, 0.0, 0.0])
    for got, want in zip(out[:5], [p[0::bpw], v_b, w_b, g_b, t_b]):
        np.testing.assert_allclose(got.numpy(), want, atol=1e-5)
    np.testing.assert_allclose(out[5].numpy()[:, :3], cam_p, atol=1e-5)


@wp.kernel
def _match(colors: wp.array[wp.uint32], hue: float, tol: float, chroma: float, out: wp.array[wp.int32]):
    i = wp.tid()
    out[i] = wp.where(matches_target(colors[i], hue, tol, chroma), 1, 0)


@pytest.mark.parametrize("target", [(1.0, 0.0, 0.0), (0.0, 0.8, 0.1), (0.2, 0.3, 1.0), (1.0, 0.9, 0.0)])
def test_colour_segmentation_matches_numpy(device, target):
    rng = np.random.default_rng(1)
    rgb8 = rng.integers(0, 256, size=(20000, 3))
    # add shades of the target itself (a lit sphere): every one of them must match
    shades = np.outer(np.linspace(0.3, 1.0, 50), target) * 255
    rgb8 = np.concatenate([rgb8, np.round(shades).astype(int)])
    packed = (rgb8[:, 0] | (rgb8[:, 1] << 8) | (rgb8[:, 2] << 16) | (255 << 24)).astype(np.uint32)
    hue = target_hue_deg(target)
    out = wp.zeros(len(packed), dtype=wp.int32, device=device)
    wp.launch(_match, dim=len(packed), inputs=[wp.array(packed, dtype=wp.uint32, device=device), hue, 20.0, 0.15],
              outputs=[out], device=device)
    want = color_matches_target(rgb8 / 255.0, target, 20.0, 0.15)
    got = out.numpy().astype(bool)
    # float32 (kernel) and float64 (reference) may disagree exactly on a boundary
    assert (got != want).mean() < 1e-3
    assert got[-50:].all()
    assert not got[np.all(rgb8 == rgb8[:, :1], axis=1)].any()  # greys never match
