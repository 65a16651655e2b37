"""``hypgeo._rowwise.row_block_size``: the engine's row-block size for a ``with`` block (what
benchmarks/row_blocks.py times blocks against one piece with), set, used and restored."""

import pytest
import torch

import hypgeo._rowwise as R
from hypgeo import poincare as P


def _blocks(rows: int, monkeypatch) -> list[slice] | None:
    """The row slices the engine takes for ``rows`` contiguous CPU rows, with two intra-op threads."""
    monkeypatch.setattr(R, "_intra_op_threads", lambda: 2)
    return R._row_blocks((torch.zeros(rows, 3),), (), -1)


def test_the_size_holds_inside_the_block_and_is_restored_after(monkeypatch):
    default = R._ROW_BLOCK
    assert len(_blocks(3 * default, monkeypatch)) == 3
    with R.row_block_size(5):
        assert R._ROW_BLOCK == 5
        assert [(s.start, s.stop) for s in _blocks(12, monkeypatch)] == [(0, 5), (5, 10), (10, 12)]
        with R.row_block_size(1 << 62):  # beyond the row count: one piece
            assert _blocks(3 * default, monkeypatch) is None
        assert R._ROW_BLOCK == 5
    assert R._ROW_BLOCK == default


def test_the_size_is_restored_when_the_block_raises():
    default = R._ROW_BLOCK
    with pytest.raises(RuntimeError, match="inside"):
        with R.row_block_size(7):
            raise RuntimeError("inside")
    assert R._ROW_BLOCK == default


def test_an_op_gives_the_same_values_in_blocks_and_in_one_piece(monkeypatch):
    monkeypatch.setattr(R, "_intra_op_threads", lambda: 2)
    taken, row_blocks = [], R._row_blocks
    monkeypatch.setattr(R, "_row_blocks", lambda *a: taken.append(row_blocks(*a)) or taken[-1])
    g = torch.Generator().manual_seed(0)
    x = P.expmap0(torch.randn(40, 4, generator=g, dtype=torch.float64))
    y = P.expmap0(torch.randn(40, 4, generator=g, dtype=torch.float64))
    with R.row_block_size(6):
        blocked = P.mobius_add(x, y)
    assert taken and len(taken[-1]) == 7  # 40 rows in blocks of 6
    with R.row_block_size(1 << 62):
        whole = P.mobius_add(x, y)
    assert taken[-1] is None
    assert torch.equal(blocked, whole)


@pytest.mark.parametrize("rows", [0, -1, True, 2.5, "8"])
def test_a_bad_size_is_refused_naming_it(rows):
    default = R._ROW_BLOCK
    with pytest.raises(ValueError, match=f"rows must be a positive int, got {rows!r}"):
        with R.row_block_size(rows):
            pass
    assert R._ROW_BLOCK == default
