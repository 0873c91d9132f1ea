"""The kernel's cap on real-time threads, as the worker reads it (vrx_sim.worker.cpu)."""

from __future__ import annotations

from pathlib import Path

import pytest

from vrx_sim.worker import cpu


def _kernel(tmp_path: Path, runtime: str, period: str = "1000000") -> Path:
    (tmp_path / "sched_rt_runtime_us").write_text(runtime + "\n")
    (tmp_path / "sched_rt_period_us").write_text(period + "\n")
    return tmp_path


def test_the_cap_is_the_runtimes_share_of_the_period_and_none_when_lifted() -> None:
    assert cpu.cap_pct(950_000, 1_000_000) == pytest.approx(95.0)  # Linux's default
    assert cpu.cap_pct(10_000, 20_000) == pytest.approx(50.0)
    assert cpu.cap_pct(-1, 1_000_000) is None  # lifted
    assert cpu.cap_pct(1_000_000, 1_000_000) is None  # the whole period: no cap
    with pytest.raises(ValueError, match="period of 0 us"):
        cpu.cap_pct(950_000, 0)


def test_the_cap_is_read_from_the_kernels_settings_or_none_where_they_cannot_be_read(tmp_path: Path) -> None:
    assert cpu.realtime_cap_pct(_kernel(tmp_path, "950000")) == pytest.approx(95.0)
    assert cpu.realtime_cap_pct(_kernel(tmp_path, "-1")) is None
    assert cpu.realtime_cap_pct(_kernel(tmp_path, "garbled")) is None
    assert cpu.realtime_cap_pct(tmp_path / "missing") is None


def test_this_machines_cap_is_what_its_kernel_says() -> None:
    kernel = cpu.PROC_SYS_KERNEL
    if not (kernel / "sched_rt_runtime_us").exists():
        pytest.skip("no /proc/sys/kernel real-time settings here (not Linux)")
    runtime = int((kernel / "sched_rt_runtime_us").read_text())
    period = int((kernel / "sched_rt_period_us").read_text())
    assert cpu.realtime_cap_pct() == cpu.cap_pct(runtime, period)
