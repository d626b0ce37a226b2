"""The plant's realization blocks on several threads give the bits of one thread and of each
realization alone.

``SimulatedPlant.measure`` splits a call's realizations into blocks and runs them on the
thread pool when several cores are usable (``DSPGD_FFT_WORKERS``); each realization draws
only from its own streams, so the readings (metric, local metrics, slopes, with detector
noise) must not depend on the split, on the thread, nor on the batch.
"""

from __future__ import annotations

import numpy as np
import pytest

from dspgd.backend import default_workers, in_serial_section, serial_section
from dspgd.methods import System, build
from dspgd.optics.pupil import Pupil
from dspgd.optics.turbulence import kolmogorov_screens
from dspgd.plant.aberrations import StaticAberration
from dspgd.plant.realization_blocks import MIN_FRAMES_PER_THREAD

B, K = 8, 3  # 24 frames: more than 2 * MIN_FRAMES_PER_THREAD, so two blocks on two threads


def _system(noisy: bool) -> System:
    system = System().with_(n_actuators=8)
    if noisy:
        system = system.with_({"sensor.photons": 2e4, "sensor.read_noise": 1.0})
    return system


def _readings(method: str, noisy: bool, workers: int, monkeypatch, rows=None) -> list:
    monkeypatch.setenv("DSPGD_FFT_WORKERS", str(workers))
    screens = kolmogorov_screens(Pupil(64, 0.8), 6.0, batch=B, seed=3).astype(np.float32)
    system = _system(noisy).with_(n_pix=64)
    realizations = list(range(B)) if rows is None else rows
    plant, _ = build(method, StaticAberration(screens[realizations]), system, seed=5,
                     realizations=realizations)  # fmt: skip
    rng = np.random.default_rng(11)
    out = []
    for _ in range(2):  # two calls: the streams advance the same way
        c = 0.05 * rng.standard_normal((B, K, plant.n_commands))
        rd = plant.measure(c[realizations])
        out.append(rd)
    return out


def _same(a, b) -> None:
    for x, y in zip(a, b, strict=True):
        for name in ("metric", "local", "slopes"):
            u, v = getattr(x, name), getattr(y, name)
            assert (u is None) == (v is None), name
            if u is not None:
                np.testing.assert_array_equal(u, v, err_msg=name)


@pytest.mark.parametrize(
    ("method", "noisy"),
    [("spgd", False), ("dspgd2-pdi", True), ("dspgd2-sh", True), ("dspgd4", True)],
)
def test_threaded_blocks_give_the_bits_of_one_thread_and_of_each_row(method, noisy, monkeypatch):
    assert B * K >= 2 * MIN_FRAMES_PER_THREAD
    two = _readings(method, noisy, 2, monkeypatch)
    one = _readings(method, noisy, 1, monkeypatch)
    _same(two, one)
    for r in (0, B - 1):  # a realization alone (B = 1: one block, one thread)
        alone = _readings(method, noisy, 2, monkeypatch, rows=[r])
        for x, y in zip(two, alone, strict=True):
            np.testing.assert_array_equal(x.metric[r : r + 1], y.metric)
            if x.local is not None:
                np.testing.assert_array_equal(x.local[r : r + 1], y.local)
            if x.slopes is not None:
                np.testing.assert_array_equal(x.slopes[r : r + 1], y.slopes)
    if noisy:  # the detector noise is really drawn: a noiseless plant reads otherwise
        clean = _readings(method, False, 2, monkeypatch)
        assert not np.array_equal(clean[0].local, two[0].local)


def test_the_blocks_split_only_where_each_thread_gets_enough_frames(monkeypatch):
    monkeypatch.setenv("DSPGD_FFT_WORKERS", "2")
    screens = kolmogorov_screens(Pupil(64, 0.8), 6.0, batch=B, seed=3).astype(np.float32)
    plant, _ = build("spgd", StaticAberration(screens), _system(False).with_(n_pix=64))
    assert plant._row_blocks(B, K) == [slice(0, 4), slice(4, 8)]
    assert plant._row_blocks(B, 1) == [slice(0, 8)]  # 8 frames: one thread
    assert plant._row_blocks(1, 40) == [slice(0, 1)]  # one realization: one block
    monkeypatch.setenv("DSPGD_FFT_WORKERS", "1")
    assert plant._row_blocks(B, K) == [slice(0, 8)]


def test_a_serial_section_keeps_its_thread_to_one_worker(monkeypatch):
    monkeypatch.setenv("DSPGD_FFT_WORKERS", "2")
    assert default_workers() == 2 and not in_serial_section()
    with serial_section():
        with serial_section():
            assert default_workers() == 1 and in_serial_section()
        assert default_workers() == 1
    assert default_workers() == 2 and not in_serial_section()


def test_single_thread_blas_counts_uses_from_several_threads():
    """Threads entering and leaving the BLAS context at once (the Shack-Hartmann's products
    in the plant's realization blocks) keep one count: BLAS is single-threaded while any
    use is open and back to its own thread count after the last."""
    import threading

    from threadpoolctl import threadpool_info

    import dspgd.backend as backend
    from dspgd.backend import single_thread_blas

    def blas_threads() -> list[int]:
        return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]

    before = blas_threads()
    errors = []

    def work() -> None:
        try:
            for _ in range(300):
                with single_thread_blas():
                    if any(n != 1 for n in blas_threads()[:1]):
                        errors.append("BLAS not single-threaded inside")
        except Exception as exc:  # noqa: BLE001 - reported below
            errors.append(repr(exc))

    with single_thread_blas():
        threads = [threading.Thread(target=work) for _ in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=120)
    assert not errors, errors[:3]
    assert backend._BLAS_DEPTH[0] == 0
    assert blas_threads() == before
