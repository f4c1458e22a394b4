"""Importers of the real data sets."""

from __future__ import annotations

import numpy as np
import pytest

from visuoteach.demo.importers import load_dvrk_needle_insertion, load_robottasks
from visuoteach.errors import DataNotFoundError
from visuoteach.geometry import se3


def test_robottasks(data_root):
    demos = load_robottasks("bottle2shelf", root=data_root / "robottasks_6dof")
    raw = np.load(data_root / "robottasks_6dof" / "pos_ori" / "bottle2shelf.npy")
    assert len(demos) == raw.shape[0] == 9
    d = demos[3]
    assert d.tools == ("panda",) and d.pose_frame("panda") == "base" and len(d.times["panda"]) == 1000
    np.testing.assert_allclose(d.poses["panda"][:, :3, 3], raw[3, :, :3] * 0.01)
    q = se3.to_quat(d.poses["panda"])  # x, y, z, w
    qw_first = raw[3, :, 3:] / np.linalg.norm(raw[3, :, 3:], axis=1, keepdims=True)
    np.testing.assert_allclose(np.abs(np.sum(q * qw_first[:, [1, 2, 3, 0]], axis=1)), 1.0, atol=1e-9)
    with pytest.raises(DataNotFoundError, match="nosuchtask"):
        load_robottasks("nosuchtask", root=data_root / "robottasks_6dof")


def test_dvrk(data_root):
    demos = load_dvrk_needle_insertion([1, 2], root=data_root / "dvrk_needle_insertion")
    assert [d.metadata["trial"] for d in demos] == [1, 2]
    # Trial 1 has 160 steps (DatasetSize.csv).
    assert len(demos[0].times["arm1"]) == 160 and demos[0].times["arm1"][1] == pytest.approx(0.05)
    assert demos[0].pose_frame("arm2") == "base2"
    with pytest.raises(DataNotFoundError, match=r"no trials \[999\]"):
        load_dvrk_needle_insertion([999], root=data_root / "dvrk_needle_insertion")
