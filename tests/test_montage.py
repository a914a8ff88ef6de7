import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from panovine.montage import view_grid


def _solid_frames(count: int, height: int, width: int) -> np.ndarray:
    """Frame i is a solid colour that encodes i, so tiles can be found again in the grid."""
    frames = np.zeros((count, height, width, 3), np.uint8)
    for i in range(count):
        frames[i] = (200, (37 * i) % 256, 10 + i)
    return frames


def _find_tile(grid: np.ndarray, color) -> tuple[int, int, int, int]:
    """Bounding box (top, left, bottom, right) of the pixels exactly of `color`."""
    ys, xs = np.nonzero(np.all(grid == np.asarray(color, np.uint8), axis=-1))
    assert ys.size, f"colour {color} not found in grid"
    return ys.min(), xs.min(), ys.max() + 1, xs.max() + 1


def test_19_views_in_rows_of_7_keep_every_pixel():
    frames = _solid_frames(19, 96, 96)
    grid = view_grid(frames)
    assert grid.dtype == np.uint8 and grid.ndim == 3 and grid.shape[2] == 3
    boxes = [_find_tile(grid, frames[i, 0, 0]) for i in range(19)]
    for top, left, bottom, right in boxes:
        assert (bottom - top, right - left) == (96, 96)  # whole tile present, nothing drawn over it
    # row-major order: tiles 0..6 share a row, tile 7 starts the next row below tile 0
    assert len({b[0] for b in boxes[:7]}) == 1
    assert boxes[7][0] > boxes[0][2] and boxes[7][1] == boxes[0][1]
    assert all(boxes[i][1] < boxes[i + 1][1] for i in range(6))
    assert boxes[18][0] == boxes[14][0]  # 3 rows: 7 + 7 + 5


def test_black_frame_stays_a_visible_labelled_tile():
    frames = _solid_frames(3, 64, 64)
    frames[1] = 0
    grid = view_grid(frames, columns=3)
    top, left, bottom, right = _find_tile(grid, frames[0, 0, 0])
    gap = left  # the grid starts with one gap
    black_left = right + gap
    tile = grid[top:bottom, black_left : black_left + 64]
    assert np.all(tile == 0)
    # separators around the black tile are not black, so its outline is visible
    assert np.all(grid[top:bottom, black_left - gap : black_left] > 0)
    assert np.all(grid[top:bottom, black_left + 64 : black_left + 64 + gap] > 0)
    # its label strip above holds bright text
    assert grid[:top, black_left : black_left + 64].max() > 150


def test_labels_are_drawn_and_differ():
    frames = np.zeros((2, 96, 96, 3), np.uint8)
    a = view_grid(frames, labels=["cam 00", "cam 00"], columns=2)
    b = view_grid(frames, labels=["cam 00", "cam 17"], columns=2)
    assert a.shape == b.shape
    half = a.shape[1] // 2
    assert np.array_equal(a[:, :half], b[:, :half])
    assert not np.array_equal(a[:, half:], b[:, half:])


def test_long_label_does_not_spill_into_neighbour():
    frames = _solid_frames(2, 48, 48)
    plain = view_grid(frames, labels=["", ""], columns=2)
    long = view_grid(frames, labels=["a very long label that cannot fit", ""], columns=2)
    _, left, _, _ = _find_tile(plain, frames[1, 0, 0])
    assert np.array_equal(plain[:, left - 2 :], long[:, left - 2 :])


@pytest.mark.parametrize(
    "frames, kwargs",
    [
        (np.zeros((2, 8, 8), np.uint8), {}),
        (np.zeros((2, 8, 8, 3), np.float32), {}),
        (np.zeros((0, 8, 8, 3), np.uint8), {}),
        (np.zeros((2, 8, 8, 3), np.uint8), {"labels": ["only one"]}),
        (np.zeros((2, 8, 8, 3), np.uint8), {"columns": 0}),
    ],
)
def test_bad_input_is_refused(frames, kwargs):
    with pytest.raises(ValueError):
        view_grid(frames, **kwargs)


@settings(max_examples=30, deadline=None)
@given(
    count=st.integers(1, 25),
    height=st.integers(8, 80),
    width=st.integers(8, 120),
    columns=st.integers(1, 9),
)
def test_any_layout_holds_every_tile_once(count, height, width, columns):
    frames = _solid_frames(count, height, width)
    grid = view_grid(frames, columns=columns)
    rows = -(-count // min(columns, count))
    assert grid.shape[0] > rows * height and grid.shape[1] > min(columns, count) * width
    for i in range(count):
        top, left, bottom, right = _find_tile(grid, frames[i, 0, 0])
        assert (bottom - top, right - left) == (height, width)
