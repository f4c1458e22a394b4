"""Figure benchmark: one motion-primitive figure (``visuoteach.learn.plot.plot_primitive``).

Run: ``PYTHONPATH=src python benchmarks/figures.py``. Prints medians of CPU time and the ratio against
the previous layout measured in the same process.

A synthetic sewing task (``visuoteach.demo.synthetic``, 5 demonstrations, tools A, B and the mandrel: a
3 x 3 grid of axes per primitive). The baseline is the same function drawn the way it was before: the
margins by ``Figure.tight_layout`` (which draws the figure once more to measure its labels) and every
legend at ``loc="best"`` (which tests its candidate places against all the lines' points); both are put
back by wrapping matplotlib's own methods, so the figure is otherwise the same.
"""

from __future__ import annotations

import tempfile
from contextlib import contextmanager
from pathlib import Path

from matplotlib.axes import Axes
from matplotlib.figure import Figure

from _timing import median_cpu_s
from visuoteach.demo.synthetic import sewing_demos
from visuoteach.learn import fit_task
from visuoteach.learn.plot import plot_primitive


@contextmanager
def _previous_layout():
    adjust, legend = Figure.subplots_adjust, Axes.legend

    def tight(self, *args, **kwargs):
        Figure.subplots_adjust = adjust  # tight_layout sets its margins through it
        try:
            self.tight_layout()
        finally:
            Figure.subplots_adjust = tight

    def best(self, *args, **kwargs):
        kwargs["loc"] = "best"
        return legend(self, *args, **kwargs)

    Figure.subplots_adjust, Axes.legend = tight, best
    try:
        yield
    finally:
        Figure.subplots_adjust, Axes.legend = adjust, legend


def main() -> None:
    model = fit_task(sewing_demos(5, seed=0), k_values=range(1, 5), n_reference=200)
    prim = max(model.primitives, key=lambda p: len(p.streams))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "p.png"
        ours = median_cpu_s(lambda: plot_primitive(prim, path), repeat=5)
        with _previous_layout():
            before = median_cpu_s(lambda: plot_primitive(prim, path), repeat=5)
    print(
        f"plot_primitive ({len(prim.streams)} tools)   ours {ours * 1e3:7.0f} ms CPU   tight_layout + best legends "
        f"{before * 1e3:7.0f} ms CPU   speed-up x{before / ours:5.2f}"
    )


if __name__ == "__main__":
    main()
