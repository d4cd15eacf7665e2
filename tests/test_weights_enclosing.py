"""Weights rule "enclosing": distance weights among the parts of the solids that enclose a point.

The models: two separate boxes (the one of tests/test_multi_solid.py: a 20 x 20 x 10 cm box and a 10 x 10 x 5 cm
box 1 cm above it), a cube alone, and a sphere inside a box. Expected values come from the geometry: a point
inside one box is enclosed by that box only; the gap between the boxes by none; a sphere whose surface lies
inside a box bounds an inclusion of that box (one solid); and separate solids whose weights do not reach each
other give a block-diagonal mass matrix and move independently (a free box under gravity falls as a rigid body).
"""
from __future__ import annotations

import numpy as np
import pytest

import smem
from smem_core.geometry import Model
from smem_core.scene import load_scene
from smem_core.simulation import build_system
from smem_plugins.geometry import generators
from smem import write_model
from small_scenes import lower_box, model_file_scene, two_boxes
from smem_plugins.weighting.common import enclosed_by, solid_labels

G = 9.8
DT = 0.01


def _scene(path, rule="enclosing", **over) -> dict:
    over.setdefault("kinematics", {"weights": {"type": "raycast_smooth", "cutoff_scale": 1.0, "threshold": 0.0,
                                               "rule": rule}})
    over.setdefault("quadrature", {"type": "raycast_aligned", "cells_per_piece": 4})
    return model_file_scene(path, "enclosing", DT, **over)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("enclosing")
    ball = generators.sphere(0.03, center=(0.1, 0.1, 0.05))
    out = {}
    for name, model in (("two", two_boxes()),
                        ("cube", generators.box((0, 0, 0), (0.1, 0.1, 0.1), degree=2)),
                        ("nested", Model(parts=list(lower_box().parts) + list(ball.parts), source="ball in a box"))):
        out[name] = folder / f"{name}.json"
        write_model(model, out[name])
    return out


@pytest.fixture(scope="module")
def two(files):
    return smem.build(_scene(files["two"]))


def test_solids_and_enclosure_follow_the_geometry(files, two):
    labels = two.field.solids
    assert list(labels) == [labels[0]] * 6 + [labels[6]] * 6 and labels[0] != labels[6]
    lo, up = int(labels[0]), int(labels[6])
    X = np.array([[0.1, 0.1, 0.05], [0.1, 0.1, 0.13], [0.1, 0.1, 0.105], [0.3, 0.1, 0.05], [0.02, 0.02, 0.13]])
    inside = enclosed_by(two.rest.caster, labels, X)
    expect = np.zeros((5, 2), dtype=bool)
    expect[0, lo] = expect[1, up] = True  # in the lower box; in the upper one; the gap and outside: none
    np.testing.assert_array_equal(inside, expect)
    # a ball inside a box bounds an inclusion of it: one solid
    km = smem.build(_scene(files["nested"]))
    assert km.rest.n_parts > 6 and np.all(solid_labels(km.rest) == 0)


def test_no_weight_crosses_between_separate_solids(two):
    W = two.weights.values.toarray()
    up = two.quadrature_points[:, 2] > 0.105
    assert up.sum() > 0 and (~up).sum() > 0
    assert np.all(W[up][:, :6] == 0.0) and np.all(W[~up][:, 6:] == 0.0)
    # each box keeps weight from all its faces, and the weights are a partition of unity
    assert np.all((W[up][:, 6:] > 0).any(axis=0)) and np.all((W[~up][:, :6] > 0).any(axis=0))
    np.testing.assert_allclose(W.sum(axis=1), 1.0, atol=1e-12)


def test_on_one_solid_it_is_the_distance_rule(files):
    a = smem.build(_scene(files["cube"], rule="enclosing"))
    b = smem.build(_scene(files["cube"], rule="distance"))
    assert (a.weights.values != b.weights.values).nnz == 0
    np.testing.assert_array_equal(a.weights.gradients, b.weights.gradients)


def test_two_boxes_mass_is_block_diagonal_and_each_block_definite(files):
    system, _ = build_system(_scene(files["two"]), cache=False)
    M = system.mass_scalar.toarray()
    n = M.shape[0] // 2  # 54 control points per box (biquadratic faces, shared edges merged)
    assert M.shape[0] == 108
    # zero but for rounding (the fit's reduction mixes the coefficient columns in floating point)
    assert np.abs(M[:n, n:]).max() <= 1e-12 * np.abs(M).max()
    for block in (M[:n, :n], M[n:, n:]):
        ev = np.linalg.eigvalsh(block)
        assert ev[0] > 1e-7 * ev[-1], ev[:4]


def test_upper_box_falls_freely_with_the_lower_box_pinned(files):
    data = _scene(files["two"], loads=[{"type": "gravity", "acceleration": [0.0, 0.0, -G]}],
                  boundary_conditions=[{"type": "pin", "region": {"parts": list(range(6))}}])
    system, _ = build_system(data, cache=False)
    integ = load_scene(data).stage("integrator")
    integ.setup(system, 3)
    state = integ.initial_state(system)
    d = system.disc
    for n in (1, 2, 3):
        state = integ.step(system, state)
        q = np.asarray(state.q).reshape(-1, 3)
        # backward Euler from rest under uniform gravity: a free solid translates rigidly by -g h^2 n (n + 1) / 2
        drop = np.array([0.0, 0.0, -G * DT ** 2 * n * (n + 1) / 2])
        np.testing.assert_allclose(q[54:] - d.q0[54:], np.broadcast_to(drop, (54, 3)), atol=1e-9 * G * (n * DT) ** 2)
        np.testing.assert_array_equal(q[:54], d.q0[:54])
