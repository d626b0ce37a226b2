"""Blocks of realizations: how one ``measure`` call of the simulated plant is split and run.

A call's frames are independent per realization (each draws only from its own generators),
so they may go through in blocks of rows, in any order, on any thread, with the same bits:

* :func:`row_blocks` -- the blocks: all ``B`` rows at once; blocks that keep the phase stack
  under :data:`MAX_STACK_BYTES` (e.g. the WFC's 2n-frame calibration of 50 screens); and,
  on several cores, at least one block per core when each gets
  :data:`MIN_FRAMES_PER_THREAD` frames;
* :func:`map_blocks` -- runs a function over the blocks, in order of the blocks: the first
  on the calling thread, the others on :func:`~dspgd.backend.thread_pool`, each inside a
  :class:`~dspgd.backend.serial_section` (its FFTs on its own thread, so no block waits on
  the pool it runs in). FFTW, numpy's loops and the compiled kernels release the GIL.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from dspgd.backend import default_workers, serial_section, thread_pool

#: Largest float32 phase stack one ``measure`` call forms at once (bytes): a call with more
#: frames x realizations runs in blocks of realizations (same bits, bounded memory).
MAX_STACK_BYTES = 64 * 2**20

#: A ``measure`` call goes to several threads, a block of realizations each, only when each
#: gets at least this many frames: waking a second core costs about as much as the FFT of
#: one frame saves.
MIN_FRAMES_PER_THREAD = 8


def row_blocks(b: int, k: int, n_pix: int, together: bool = False) -> list[slice]:
    """The realization blocks of a call with ``k`` frames of ``b`` realizations.

    Parameters
    ----------
    b : int
        Realizations ``B``.
    k : int
        Frames per realization ``K``.
    n_pix : int
        Pupil side ``P`` (the phase stack is ``(B, K, P, P)`` float32).
    together : bool, default False
        All rows in one block (a tip/tilt stage updates from all rows' mean residual).

    Returns
    -------
    list of slice
        Contiguous blocks of rows covering ``0 .. B``.
    """
    if together:
        return [slice(0, b)]
    per_row = k * n_pix**2 * 4  # float32 phase of one realization's frames
    step = max(1, min(b, MAX_STACK_BYTES // max(per_row, 1)))
    workers = default_workers()
    if workers > 1 and b * k >= 2 * MIN_FRAMES_PER_THREAD:  # realization blocks on the cores
        share = -(-b // min(workers, b * k // MIN_FRAMES_PER_THREAD))
        step = min(step, max(1, share))
    return [slice(r, min(r + step, b)) for r in range(0, b, step)]


def map_blocks(fn: Callable[[slice], Any], blocks: list[slice]) -> list[Any]:
    """``[fn(rows) for rows in blocks]``, the blocks on several threads when there are several.

    Parameters
    ----------
    fn : callable
        ``fn(rows)`` for a block of rows; it must touch only those rows' state.
    blocks : list of slice
        The blocks (:func:`row_blocks`).

    Returns
    -------
    list
        The results, in the order of ``blocks``.
    """
    if len(blocks) == 1:  # one block: its FFTs may still use the cores
        return [fn(blocks[0])]

    def run(rows: slice) -> Any:
        with serial_section():
            return fn(rows)

    futures = [thread_pool().submit(run, rows) for rows in blocks[1:]]
    return [run(blocks[0])] + [f.result() for f in futures]
