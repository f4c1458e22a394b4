"""Importers of the real demonstration sets in ``../shared/data`` into :class:`Demonstration` records.

Neither set carries timestamps or tool states: both are single-primitive demonstrations sampled at a
fixed rate, given here as a parameter (``dt_s``) with the rate the sets' documentation implies.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.io import loadmat

from visuoteach.datasets import data_dir
from visuoteach.demo.demonstration import Demonstration
from visuoteach.errors import DataNotFoundError, InvalidInputError
from visuoteach.geometry import se3

__all__ = ["load_dvrk_needle_insertion", "load_robottasks"]


def load_robottasks(
    task: str | Path = "openbox",
    *,
    root: Path | None = None,
    position_scale: float = 0.01,
    dt_s: float = 0.01,
) -> list[Demonstration]:
    """The RoboTasks 6-DoF demonstrations of one task (Franka Panda, kinesthetic; Auddy et al., MIT).

    Parameters
    ----------
    task : str or path
        A task name in ``robottasks_6dof/pos_ori`` (``"openbox"``, ``"bottle2shelf"``) or a ``.npy`` path
        holding an array ``(n_demos, n_steps, 7)`` of ``[px, py, pz, qw, qx, qy, qz]``.
    root : path, optional
        The set's folder (``data_dir("robottasks_6dof")`` when omitted).
    position_scale : float
        Metres per unit of the stored positions. The set stores rescaled positions ("values of tens");
        0.01 (centimetres) puts them in a plausible Panda workspace (0.4-0.5 m forward), an assumption,
        not a documented unit.
    dt_s : float
        Sample period (s); the set has no timestamps (1000 steps per demonstration).

    Returns
    -------
    list of Demonstration
        One per demonstration, tool ``"panda"`` in frame ``"base"``; quaternions are normalised and their
        sign is irrelevant (they become rotation matrices).
    """
    path = Path(task)
    if path.suffix != ".npy":
        path = (Path(root) if root is not None else data_dir("robottasks_6dof")) / "pos_ori" / f"{task}.npy"
    if not path.is_file():
        raise DataNotFoundError(f"robottasks: {path} not found")
    a = np.load(path)
    if a.ndim != 3 or a.shape[2] != 7:
        raise InvalidInputError(f"robottasks {path}: expected shape (n_demos, n_steps, 7), got {a.shape}")
    out = []
    for i, d in enumerate(a):
        q_wxyz = d[:, 3:]
        q = q_wxyz[:, [1, 2, 3, 0]] / np.linalg.norm(q_wxyz, axis=1, keepdims=True)
        T = se3.from_quat(q, d[:, :3] * position_scale)
        meta = {
            "task": path.stem,
            "tools": ["panda"],
            "rig": "Franka Emika Panda (RoboTasks, kinesthetic)",
            "pose_frames": {"panda": "base"},
            "demo_index": i,
        }
        out.append(Demonstration({"panda": np.arange(len(d)) * dt_s}, {"panda": T}, (), meta, f"{path}[{i}]"))
    return out


def load_dvrk_needle_insertion(
    trials: list[int] | None = None,
    *,
    root: Path | None = None,
    dt_s: float = 0.05,
) -> list[Demonstration]:
    """The D-LfD needle insertions on a da Vinci Research Kit, both arms (University of Lincoln, MIT).

    Parameters
    ----------
    trials : list of int, optional
        Trial numbers (folders of ``trials/``); all when omitted.
    root : path, optional
        The set's folder (``data_dir("dvrk_needle_insertion")`` when omitted).
    dt_s : float
        Sample period (s). The set logs no timestamps; its README gives 7-10 s per trial for 129-220
        steps, about 20 Hz, hence 0.05 s.

    Returns
    -------
    list of Demonstration
        Tools ``"arm1"`` (the needle arm) and ``"arm2"`` (the tissue arm), each in its own base frame
        (``pose_frames`` ``base1``, ``base2``), poses in metres.
    """
    root = Path(root) if root is not None else data_dir("dvrk_needle_insertion")
    folders = sorted((p for p in (root / "trials").iterdir() if p.name.isdigit()), key=lambda p: int(p.name))
    if trials is not None:
        wanted = set(trials)
        folders = [p for p in folders if int(p.name) in wanted]
        missing = wanted - {int(p.name) for p in folders}
        if missing:
            raise DataNotFoundError(f"dvrk_needle_insertion {root}: no trials {sorted(missing)}")
    out = []
    for folder in folders:
        file = folder / "Data.mat"
        if not file.is_file():
            raise DataNotFoundError(f"dvrk_needle_insertion: {file} not found")
        cells = loadmat(file)["Data"].ravel()
        T1 = np.stack([np.asarray(c.ravel()[2], dtype=float) for c in cells])
        T2 = np.stack([np.asarray(c.ravel()[3], dtype=float) for c in cells])
        times = np.arange(len(cells)) * dt_s
        meta = {
            "task": "needle_insertion",
            "tools": ["arm1", "arm2"],
            "rig": "da Vinci Research Kit (D-LfD)",
            "pose_frames": {"arm1": "base1", "arm2": "base2"},
            "trial": int(folder.name),
        }
        out.append(Demonstration({"arm1": times, "arm2": times}, {"arm1": T1, "arm2": T2}, (), meta, str(file)))
    return out
