"""Frame sources: video files, live-capture devices (driven here by video files), image folders, and
pairing of unsynchronised streams by timestamp, on small files written in tmp_path."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from visuoteach.errors import DataNotFoundError, InvalidInputError
from visuoteach.vision.frames import Frame, FrameSource
from visuoteach.vision.sources import (
    ImageFolderStream,
    IndexPairs,
    StereoCameras,
    TimestampPairs,
    VideoFileStream,
    open_image_folders,
    open_stereo,
    open_videos,
)

SIZE = (64, 48)


def _frame(level: int, size: tuple[int, int] = SIZE) -> np.ndarray:
    """A frame whose mean grey level encodes its number (6 levels apart: survives MJPG compression)."""
    w, h = size
    return np.full((h, w, 3), level, np.uint8)


def _level(image: np.ndarray) -> int:
    return round(float(image.mean()) / 6.0)


def _video(path: Path, n: int, fps: float, offset: int = 0, size: tuple[int, int] = SIZE) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, size)
    assert writer.isOpened()
    for i in range(n):
        writer.write(_frame(6 * (i + offset), size))
    writer.release()
    return path


def _folder(path: Path, names: list[str], size: tuple[int, int] = SIZE) -> Path:
    path.mkdir()
    for i, name in enumerate(names):
        cv2.imwrite(str(path / name), _frame(6 * i, size)[:, :, 0])
    return path


def test_two_video_files_pair_frame_by_frame(tmp_path):
    left = _video(tmp_path / "l.avi", 10, 30.0)
    right = _video(tmp_path / "r.avi", 12, 30.0)
    with open_videos(left, right) as src:
        assert isinstance(src, FrameSource) and isinstance(src, IndexPairs)
        assert src.image_size == SIZE
        pairs = list(src)
    assert [p.index for p in pairs] == list(range(10))  # stops with the shorter file
    for i, p in enumerate(pairs):
        assert _level(p.left.image) == _level(p.right.image) == i
        assert p.left.t_capture == pytest.approx(i / 30.0) and p.left.latency_s == 0.0
        assert p.left.image.shape == (48, 64, 3)


def test_video_rate_start_and_grey(tmp_path):
    stream = VideoFileStream(_video(tmp_path / "v.avi", 4, 30.0), rate_hz=10.0, start_s=2.0, grey=True)
    frames = [stream.read() for _ in range(5)]
    stream.close()
    assert frames[-1] is None
    assert [f.t_capture for f in frames[:4]] == pytest.approx([2.0, 2.1, 2.2, 2.3])
    assert frames[0].image.shape == (48, 64)


def test_stereo_cameras_grab_both_then_decode(tmp_path):
    # cv2.VideoCapture opens files like devices: the same code path as two webcams, with a fake clock.
    ticks = iter(np.arange(100) * 0.001)
    calls: list[float] = []

    def clock() -> float:
        calls.append(next(ticks))
        return calls[-1]

    src = StereoCameras(
        str(_video(tmp_path / "l.avi", 5, 30.0)), str(_video(tmp_path / "r.avi", 5, 30.0, offset=1)), clock=clock
    )
    assert src.image_size == SIZE
    pairs = list(src)
    src.close()
    assert len(pairs) == 5
    for i, p in enumerate(pairs):
        assert _level(p.left.image) == i and _level(p.right.image) == i + 1
        # grab left, grab right, then decode left and right: both grab times precede both deliveries.
        assert p.left.t_capture < p.right.t_capture < p.left.t_delivery < p.right.t_delivery
        assert p.left.t_delivery - p.left.t_capture == pytest.approx(0.002)


def _mutual_nearest(tl: np.ndarray, tr: np.ndarray, tol: float) -> list[tuple[int, int]]:
    out = []
    for i, t in enumerate(tl):
        j = int(np.argmin(np.abs(tr - t)))
        if int(np.argmin(np.abs(tl - tr[j]))) == i and abs(tr[j] - t) <= tol:
            out.append((i, j))
    return out


def test_unsynchronised_videos_pair_by_timestamp(tmp_path):
    left = _video(tmp_path / "l.avi", 30, 30.0)
    right = _video(tmp_path / "r.avi", 25, 25.0)
    src = open_videos(left, right, start_s=(0.0, 0.013), tolerance_s=1 / 60)
    assert isinstance(src, TimestampPairs)
    pairs = list(src)
    tl, tr = np.arange(30) / 30.0, 0.013 + np.arange(25) / 25.0
    want = _mutual_nearest(tl, tr, 1 / 60)
    got = [(_level(p.left.image), _level(p.right.image)) for p in pairs]
    assert got == want and len(got) >= 20
    assert all(abs(p.left.t_capture - p.right.t_capture) <= 1 / 60 for p in pairs)
    assert src.unpaired_left + len(pairs) <= 30


def test_timestamp_pairing_matches_mutual_nearest_neighbours_on_jittered_folders(tmp_path, rng):
    n = 40
    tl = np.cumsum(rng.uniform(0.02, 0.05, n))
    tr = np.cumsum(rng.uniform(0.02, 0.05, n)) + 0.01
    names = [f"f{i}.png" for i in range(n)]
    _folder(tmp_path / "L", names)
    _folder(tmp_path / "R", names)
    (tmp_path / "tl.txt").write_text(
        "# left times\n" + "".join(f"{nm} {t:.9f}\n" for nm, t in zip(names, tl, strict=True))
    )
    (tmp_path / "tr.txt").write_text("".join(f"{t:.9f}\n" for t in tr))
    tol = 0.012
    src = open_image_folders(tmp_path / "L", tmp_path / "R", timestamps=(tmp_path / "tl.txt", tmp_path / "tr.txt"),
                             tolerance_s=tol)  # fmt: skip
    pairs = list(src)
    tl_r, tr_r = np.round(tl, 9), np.round(tr, 9)
    want = _mutual_nearest(tl_r, tr_r, tol)
    got = [(_level(p.left.image), _level(p.right.image)) for p in pairs]
    assert got == want and len(got) > 10
    assert src.unpaired_left + len(got) <= n and src.unpaired_right + len(got) <= n
    assert [p.index for p in pairs] == list(range(len(pairs)))


def test_image_folders_natural_order_and_rate(tmp_path):
    names = ["img10.png", "img2.png", "img1.png"]
    # Written in the order above: img10 gets level 0, img2 level 1, img1 level 2.
    _folder(tmp_path / "L", names)
    _folder(tmp_path / "R", names)
    stream = ImageFolderStream(tmp_path / "L", rate_hz=20.0, start_s=1.0, grey=True)
    assert [f.name for f in stream.files] == ["img1.png", "img2.png", "img10.png"]
    frames = [stream.read() for _ in range(3)]
    assert [_level(f.image) for f in frames] == [2, 1, 0]
    assert [f.t_capture for f in frames] == pytest.approx([1.0, 1.05, 1.1])
    assert stream.read() is None
    pairs = list(open_image_folders(tmp_path / "L", tmp_path / "R"))
    assert len(pairs) == 3 and pairs[2].left.t_capture == pytest.approx(2 / 30)
    assert pairs[0].left.image.shape == (48, 64, 3)


def test_mismatched_sizes_are_one_line_errors(tmp_path):
    _folder(tmp_path / "L", ["a.png", "b.png"])
    _folder(tmp_path / "R", ["a.png", "b.png"], size=(32, 24))
    with pytest.raises(InvalidInputError, match="left images are 64x48 but right images 32x24") as e:
        open_image_folders(tmp_path / "L", tmp_path / "R")
    assert "\n" not in str(e.value)
    odd = tmp_path / "M"
    _folder(odd, ["a.png"])
    cv2.imwrite(str(odd / "b.png"), np.zeros((24, 32), np.uint8))
    stream = ImageFolderStream(odd)
    stream.read()
    with pytest.raises(InvalidInputError, match=r"b\.png: size 32x24 differs from 64x48 of a\.png"):
        stream.read()
    a = _video(tmp_path / "a.avi", 3, 30.0)
    b = _video(tmp_path / "b.avi", 3, 30.0, size=(32, 24))
    with pytest.raises(InvalidInputError, match="left images are 64x48 but right images 32x24"):
        open_videos(a, b)


def test_unreadable_and_missing_inputs(tmp_path):
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"this is not a video" * 100)
    with pytest.raises(InvalidInputError, match=r"video .*junk\.avi") as e:
        VideoFileStream(junk)
    assert "\n" not in str(e.value)
    with pytest.raises(DataNotFoundError, match=r"video .*none\.avi not found"):
        open_videos(tmp_path / "none.avi", junk)
    with pytest.raises(DataNotFoundError, match=r"image folder .* not found"):
        ImageFolderStream(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataNotFoundError, match="no images"):
        ImageFolderStream(tmp_path / "empty")
    bad = _folder(tmp_path / "B", ["a.png", "b.png"])
    (bad / "c.png").write_bytes(b"nope")
    stream = ImageFolderStream(bad)
    stream.read(), stream.read()
    with pytest.raises(InvalidInputError, match=r"c\.png: not a readable image"):
        stream.read()


@pytest.mark.parametrize(
    "text, words",
    [
        ("0.1\n0.2\n", "2 times for 3 images"),
        ("0.1\n0.3\n0.2\n", "must be finite and increase"),
        ("a.png 0.1\nb.png 0.2\n", "no time for image c.png"),
        ("0.1\nb.png 0.2\nc.png 0.3\n", "mixes"),
        ("0.1 0.2 0.3\n", "line 1: expected"),
        ("zero\n", "line 1: expected"),
    ],
)
def test_bad_timestamps_files(tmp_path, text, words):
    folder = _folder(tmp_path / "F", ["a.png", "b.png", "c.png"])
    ts = tmp_path / "t.txt"
    ts.write_text(text)
    with pytest.raises(InvalidInputError, match=words) as e:
        ImageFolderStream(folder, timestamps=ts)
    assert str(ts) in str(e.value)


def test_bad_pairing_arguments(tmp_path):
    folder = _folder(tmp_path / "F", ["a.png"])
    ts = tmp_path / "t.txt"
    ts.write_text("0.5\n")
    with pytest.raises(InvalidInputError, match="not both"):
        ImageFolderStream(folder, rate_hz=10.0, timestamps=ts)
    with pytest.raises(DataNotFoundError, match="timestamps file"):
        ImageFolderStream(folder, timestamps=tmp_path / "missing.txt")
    with pytest.raises(InvalidInputError, match="tolerance"):
        TimestampPairs(ImageFolderStream(folder), ImageFolderStream(folder), -1.0)


class _ListStream:
    """An in-memory stream: frame k's single pixel holds k."""

    image_size = (1, 1)

    def __init__(self, times):
        self.times, self.k = list(times), 0

    def read(self):
        if self.k >= len(self.times):
            return None
        self.k += 1
        return Frame(np.array([[self.k - 1]], np.uint8), self.times[self.k - 1], self.times[self.k - 1])

    def close(self):
        pass


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(0.001, 0.06), min_size=1, max_size=40),
    st.lists(st.floats(0.001, 0.06), min_size=1, max_size=40),
    st.floats(-0.05, 0.05),
    st.floats(0.0005, 0.04),
)
def test_pairing_is_mutual_nearest_neighbours_within_tolerance(dl, dr, offset, tol):
    tl, tr = np.cumsum(dl), np.cumsum(dr) + offset
    if len(np.unique(np.abs(tl[:, None] - tr[None, :]))) < tl.size * tr.size:
        return  # ties make the nearest neighbour ambiguous
    pairs = list(TimestampPairs(_ListStream(tl), _ListStream(tr), tol))
    got = [(int(p.left.image[0, 0]), int(p.right.image[0, 0])) for p in pairs]
    assert got == _mutual_nearest(tl, tr, tol)


def test_open_stereo_picks_the_kind(tmp_path):
    a, b = _video(tmp_path / "a.avi", 3, 30.0), _video(tmp_path / "b.avi", 3, 30.0)
    assert isinstance(open_stereo(a, b), IndexPairs)
    assert isinstance(open_stereo(str(a), str(b), tolerance_s=0.01), TimestampPairs)
    _folder(tmp_path / "L", ["x.png"])
    _folder(tmp_path / "R", ["x.png"])
    assert len(list(open_stereo(tmp_path / "L", tmp_path / "R", rate_hz=10.0))) == 1
    with pytest.raises(InvalidInputError, match="both be folders or both video files"):
        open_stereo(tmp_path / "L", b)
    with pytest.raises(InvalidInputError, match="must both be cameras"):
        open_stereo(0, b)
    with pytest.raises(InvalidInputError, match="recorded files only"):
        open_stereo(0, 1, tolerance_s=0.01)
    with pytest.raises(DataNotFoundError, match=r"nope\.avi not found"):
        open_stereo(tmp_path / "nope.avi", b)


def test_missing_camera_device_is_one_line_error():
    with pytest.raises(InvalidInputError, match=r"camera 98: cannot be opened .*no such device") as e:
        StereoCameras(98, 99)
    assert "\n" not in str(e.value)
