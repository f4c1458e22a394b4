"""``visuoteach track``: track marker tools over a stereo stream (or one camera's) and record their poses
(MCAP)."""

from __future__ import annotations

from pathlib import Path

import click
from rich.table import Table

from visuoteach.cli._app import CommandProgress, FloatRange, app, console
from visuoteach.errors import InvalidInputError
from visuoteach.vision.rigfile import load_camera, load_rig
from visuoteach.vision.sources import IMAGE_SUFFIXES, open_mono, open_stereo
from visuoteach.vision.tools import default_tools_path, load_tools
from visuoteach.vision.track import TrackSummary, track_stereo
from visuoteach.vision.tracker import TrackerConfig

#: Where the single camera's accuracy against the stereo tracker's was measured (the command that wrote it
#: is in the file: ``python benchmarks/mono_stereo.py``).
MONO_RESULTS = "results/mono_vs_stereo.json"


def _expected_pairs(*names: str) -> int | None:
    """How many pairs (or frames) the source will give, for the progress bar (None for live cameras)."""
    import cv2

    counts = []
    for name in names:
        p = Path(name)
        if p.is_dir():
            counts.append(sum(1 for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES))
        elif p.is_file():
            cap = cv2.VideoCapture(str(p))
            n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if cap.isOpened() else 0
            cap.release()
            counts.append(n if n > 0 else None)
        else:
            counts.append(None)
    if None in counts:
        return None
    return min(counts)


def _share(x: float) -> str:
    return "-" if x != x else f"{100 * x:.1f} %"


def print_summary(summary: TrackSummary) -> None:
    """The per-tool table of a tracking run."""
    table = Table(title=None, show_edge=False, pad_edge=False)
    for col, justify in (
        ("tool", "left"),
        ("frames with a pose", "right"),
        ("detected", "right"),
        ("tracked", "right"),
        ("mean reproj. error", "right"),
        ("pos. sigma", "right"),
    ):
        table.add_column(col, justify=justify)
    for s in summary.tools:
        rms = "-" if s.n_pose == 0 else f"{s.mean_reprojection_px:.3f} px"
        sigma = (
            "-"
            if s.median_position_sigma_m != s.median_position_sigma_m
            else f"{s.median_position_sigma_m * 1e3:.3f} mm"
        )
        table.add_row(
            s.tool,
            f"{s.n_pose}/{s.n_frames} ({_share(s.pose_share)})",
            _share(s.detected_share),
            _share(s.tracked_share),
            rms,
            sigma,
        )
    console.print(table)
    if summary.mono:
        console.print(
            "single camera: each pose's depth rests on the markers' apparent size alone, so it is several times "
            "less certain than across a stereo pair (pos. sigma: the median 1-sigma position uncertainty of this "
            f"run's poses; the single camera against the stereo tracker on the same renders: {MONO_RESULTS})",
            highlight=False,
            markup=False,
        )


@app.command()
@click.option(
    "--cell",
    "cell_path",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Cell file: its cameras, rig and tools (instead of --rig, --left, --right and --tools).",
)
@click.option("--rig", "rig_path", type=click.Path(dir_okay=False, path_type=Path), help="Rig file (stereo).")
@click.option(
    "--camera",
    "camera_path",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Camera file of a single camera (OpenCV calibration file; no image size needed), instead of --rig.",
)
@click.option(
    "--tools",
    "tools_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Tool file (YAML); the packaged sewing tools if omitted.",
)
@click.option("--tool", "only", multiple=True, help="Track only this tool of the file (repeatable).")
@click.option("--left", help="Left images: a folder, a video file, or a camera index.")
@click.option("--right", help="Right images, of the same kind as --left.")
@click.option("--images", help="With --camera: the camera's images (a folder, a video file, or a camera index).")
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path),
    required=True,
    help="Recording to write: a rosbag2 bag directory, or with a .mcap suffix one MCAP file.",
)
@click.option("--rate-hz", type=FloatRange(min=0, min_open=True), default=None, help="Frame rate of the files.")
@click.option(
    "--tolerance-s",
    type=FloatRange(min=0),
    default=None,
    help="Pair frames by timestamp within this tolerance (unsynchronised files); frame by frame if omitted.",
)
@click.option("--max-frames", type=click.IntRange(min=1), default=None, help="Stop after this many pairs.")
@click.option("--threads", type=click.Choice(["1", "2"]), default="2", show_default=True, help="Tracker threads.")
def track(
    cell_path: Path | None,
    rig_path: Path | None,
    camera_path: Path | None,
    tools_path: Path | None,
    only: tuple[str, ...],
    left: str | None,
    right: str | None,
    images: str | None,
    output: Path,
    rate_hz: float | None,
    tolerance_s: float | None,
    max_frames: int | None,
    threads: str,
) -> None:
    """Track the tools' markers in stereo (or with one camera) and write their poses (ToolPose stream, MCAP)."""
    cell = None
    if cell_path is not None:
        given = {"--rig": rig_path, "--camera": camera_path, "--left": left, "--right": right, "--images": images,
                 "--tools": tools_path, "--rate-hz": rate_hz, "--tolerance-s": tolerance_s}  # fmt: skip
        clash = [k for k, v in given.items() if v is not None]
        if clash:
            raise click.UsageError(f"--cell gives the cameras, rig and tools: not with {', '.join(clash)}")
        from visuoteach.experiments.cellfile import load_cell

        cell = load_cell(cell_path)
        mono, rig, tools = False, cell.cameras.load_rig(), cell.tools()
        left, right = str(cell.cameras.left), str(cell.cameras.right)
        where = cell.tools_path or default_tools_path()
    else:
        mono = _check_mode(rig_path, camera_path, left, right, images, tolerance_s)
        rig = None if mono else load_rig(rig_path)
        where = tools_path or default_tools_path()
        try:
            tools = load_tools(tools_path)
        except InvalidInputError as exc:
            # PyYAML's parse errors span several lines (with a caret drawing): keep the error one line.
            raise InvalidInputError(" ".join(str(exc).split())) from None
    if only:
        unknown = [t for t in only if t not in tools]
        if unknown:
            raise InvalidInputError(f"--tool {unknown[0]}: no such tool in {where} (it has {', '.join(tools)})")
        tools = {t: tools[t] for t in dict.fromkeys(only)}
    if output.exists():
        raise InvalidInputError(f"output {output} already exists, not overwriting")
    total = _expected_pairs(images) if mono else _expected_pairs(left, right)
    if total is not None and max_frames is not None:
        total = min(total, max_frames)
    if cell is not None:
        source = cell.open_cameras()
        meta = {"cell": str(cell_path), "rig": str(cell.cameras.rig), "left": left, "right": right}
    elif mono:
        source = open_mono(images, rate_hz=rate_hz)
        meta = {"rig": str(camera_path), "images": str(images)}
    else:
        source = open_stereo(left, right, rate_hz=rate_hz, tolerance_s=tolerance_s)
        meta = {"rig": str(rig_path), "left": str(left), "right": str(right)}
    try:
        if mono:
            rig = load_camera(camera_path, source.image_size)  # a file without a size takes the images'
        with CommandProgress() as bar:
            bar.stage("tracking frames" if mono else "tracking stereo pairs", total=total)
            summary = track_stereo(
                source,
                rig,
                tools,
                output,
                config=TrackerConfig(threads=int(threads)),
                metadata=meta,
                max_frames=max_frames,
                progress=bar.count,
                stop_on_interrupt=True,
            )
    finally:
        source.close()
    span = summary.t_last - summary.t_first
    if summary.interrupted:
        console.print("interrupted: the recording holds every pair tracked before it", highlight=False)
    unit = "frames" if mono else "stereo pairs"
    console.print(f"wrote {output}: {summary.n_frames} {unit} over {span:.3f} s", highlight=False)
    print_summary(summary)
    if summary.unseen:
        console.print(
            f"seen in fewer than two {'frames' if mono else 'pairs'} (left out of the recording's tools): "
            f"{', '.join(summary.unseen)}",
            highlight=False,
            markup=False,
        )


def _check_mode(
    rig: Path | None, camera: Path | None, left: str | None, right: str | None, images: str | None, tol: float | None
) -> bool:
    """Stereo (``--rig``, ``--left``, ``--right``) or a single camera (``--camera``, ``--images``); True for the
    latter. Anything else is a usage error."""
    if (rig is None) == (camera is None):
        raise click.UsageError("give --rig (stereo, with --left and --right) or --camera (with --images)")
    if camera is not None:
        if images is None or left is not None or right is not None:
            raise click.UsageError("--camera takes its images with --images (not --left, --right)")
        if tol is not None:
            raise click.UsageError("--tolerance-s pairs two cameras' frames: not with --camera")
        return True
    if left is None or right is None or images is not None:
        raise click.UsageError("--rig takes --left and --right (--images is for --camera)")
    return False
