"""quadmj.budget's disk check: the streamed log's size is estimated from its dimensions (an upper bound of what the
Parquet chunks take) and a flight whose log would not fit in the free space is refused with the numbers."""

from __future__ import annotations

import os

import numpy as np
import pytest

from quadmj.budget import check_disk, free_bytes, log_bytes_per_step
from quadmj.errors import ConfigError
from quadmj.runlog import storage
from unit.conftest_viz import write_synthetic_run


def test_the_estimate_counts_every_logged_number() -> None:
    # t 1, state/est/ref 3 x 17, P_diag 16, P_pos 9, u_ref/ctrl/thrust 3 x 4, meas 13, nis/nis_dof/nees/rejected 4,
    # dist/P_dist/imu_bias/P_imu_bias 4 x 6, power/energy/step_us 3: 133 float64, + 5 % for footers.
    dims = {"ns": 17, "nx": 16, "nu": 4, "nr": 4, "nm": 13}
    assert log_bytes_per_step(dims) == pytest.approx(133 * 8 * 1.05)
    assert log_bytes_per_step(dims, nd=0, nb=0) == pytest.approx(109 * 8 * 1.05)
    assert log_bytes_per_step({**dims, "nm": 0}, nm=13) == log_bytes_per_step(dims)
    with pytest.raises(ConfigError, match=r"needs the dimensions \['nr'\]"):
        log_bytes_per_step({"ns": 17, "nx": 16, "nu": 4})


def test_the_estimate_of_a_plant_bounds_what_its_log_takes_on_disk(tmp_path) -> None:
    from quadmj.plant import Plant

    est = log_bytes_per_step(Plant.from_path("os4"))  # nm = max(13, ns) = 17: either sensor suite
    assert est == pytest.approx(log_bytes_per_step({"ns": 17, "nx": 16, "nu": 4, "nr": 4, "nm": 17}))
    rd = write_synthetic_run(tmp_path / "r", n=10_000)  # the OS4's dimensions, IMU + mocap
    on_disk = sum(os.path.getsize(f) for f in storage.chunk_files(rd)) / 10_000
    assert 0.3 * est < on_disk < est, (on_disk, est)
    # Incompressible numbers of the same dims stay below the estimate too.
    rng = np.random.default_rng(0)
    log = {k: rng.standard_normal(v.shape) for k, v in storage.read_arrays(rd).items()}
    storage.write_arrays(tmp_path / "random", log)
    dense = sum(os.path.getsize(f) for f in storage.chunk_files(tmp_path / "random")) / 10_000
    assert on_disk < dense < log_bytes_per_step({"ns": 17, "nx": 16, "nu": 4, "nr": 4, "nm": 13}, nd=0, nb=0)


def test_check_disk_refuses_a_log_beyond_the_free_space_with_the_numbers(tmp_path) -> None:
    check_disk(tmp_path, 1_800_000, 1150.0, free=3_000_000_000)  # an hour at 500 Hz: 2.07 GB, fits in 3 GB
    with pytest.raises(ConfigError) as exc:
        check_disk(tmp_path / "run", 1_800_000, 1150.0, free=1_000_000_000)
    assert str(exc.value) == (
        f"the log of this flight needs about 2.07 GB (1.8e+06 control steps x 1.15 kB); 1 GB free on {tmp_path / 'run'}"
        ": at most about 8.7e+05 steps fit there; shorten run.duration or write the run elsewhere (--out)"
    )
    # The file system's own free space, found from the closest existing ancestor of a directory to be made.
    free, where = free_bytes(tmp_path / "not" / "yet")
    assert where == tmp_path and free > 0
    with pytest.raises(ConfigError, match=rf"free on {tmp_path}: at most about"):
        check_disk(tmp_path / "not" / "yet", 10 * free, 1.0)
