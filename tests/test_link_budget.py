"""Output plan words and the link-budget arithmetic (the figures quoted in docs and the report)."""

from __future__ import annotations

import pytest

from limbd.config import DeviceConfig
from limbd.link.budget import frame_overhead, link_budget
from limbd.link.errors import LinkBudgetError
from limbd.link.plan import OutputPlan, clear_timestamp
from limbd.xbus.config import Configuration, DeviceSetup


@pytest.mark.parametrize(("plan", "mode", "settings", "length"), [
    (OutputPlan(), 0x0002, 0x000, 36),
    (OutputPlan(orientation=True), 0x0006, 0x000, 52),
    (OutputPlan(orientation=True, temperature=True), 0x0007, 0x000, 56),
    (OutputPlan(data_format="fixed12.20"), 0x0002, 0x100, 36),
    (OutputPlan(data_format="fixed16.32", orientation=True), 0x0006, 0x200, 78),
    (OutputPlan(output="raw"), 0x4000, 0x000, 20),
])
def test_plan_words_and_block_lengths(plan, mode, settings, length):
    assert (plan.mode, plan.settings, plan.block_length) == (mode, settings, length)
    assert plan.settings & 0x3 == 0  # never a per-sensor sample counter on an Xbus


def test_plan_from_device_config_and_device_rules():
    plan = OutputPlan.from_device_config(DeviceConfig(orientation=True, data_format="fixed16.32"))
    assert plan == OutputPlan("calibrated", "fixed16.32", True, False)
    assert clear_timestamp(0x0000_0101) == 0x100
    with pytest.raises(ValueError, match="raw"):
        OutputPlan(output="raw", orientation=True)


def test_three_mtx_calibrated_at_100hz_fits_115200_8n1_but_not_8n2():
    b1 = link_budget(OutputPlan(), 100.0, 115200, 1, n_devices=3)
    assert (b1.payload_bytes, b1.frame_bytes, b1.bits_per_second) == (110, 115, 115_000)
    assert b1.fits and b1.tight
    b2 = link_budget(OutputPlan(), 100.0, 115200, 2, n_devices=3)
    assert b2.bits_per_second == 126_500 and not b2.fits


def test_three_mtx_calibrated_plus_quaternion_is_refused_with_the_fixes():
    b = link_budget(OutputPlan(orientation=True), 100.0, 115200, n_devices=3)
    assert (b.payload_bytes, b.frame_bytes, b.bits_per_second) == (158, 163, 163_000)
    assert not b.fits and b.min_baudrate == 230400 and int(b.max_rate_hz) == 70
    with pytest.raises(LinkBudgetError) as exc:
        b.raise_if_unfit(OutputPlan(orientation=True))
    msg = str(exc.value)
    assert "\n" not in msg and exc.value.budget is b
    for fix in ("orientation = false", "output = 'raw'", "sample_rate_hz <= 70", "baudrate >= 230400"):
        assert fix in msg


def test_raw_and_faster_links():
    assert link_budget(OutputPlan(output="raw"), 100.0, 115200, n_devices=3).bits_per_second == 67_000
    assert link_budget(OutputPlan(orientation=True), 100.0, 460800, n_devices=4).fits  # 210-byte payload


def test_payload_cap_of_the_xbus_master():
    b = link_budget(OutputPlan(orientation=True), 100.0, 921600, n_devices=5)
    assert b.payload_bytes == 262 and b.fits_baudrate and not b.fits_payload
    with pytest.raises(LinkBudgetError, match=r"254-byte cap.*0x1A.*at most 4 sensors"):
        b.raise_if_unfit(OutputPlan(orientation=True))
    assert link_budget(OutputPlan(), 100.0, 921600, n_devices=7).payload_bytes == 254  # exactly at the cap
    assert frame_overhead(254) == 5 and frame_overhead(255) == 7


def test_budget_from_a_configuration_uses_the_device_reported_lengths():
    cfg = Configuration(master_id=0x00100123, devices=(
        DeviceSetup(1, 36, 0x2, 0), DeviceSetup(2, 52, 0x6, 0), DeviceSetup(3, 20, 0x4000, 0)))
    b = link_budget(cfg, 50.0, 57600)
    assert b.block_lengths == (36, 52, 20) and b.payload_bytes == 110
    assert b.summary().startswith("115-byte frames (payload 110/254) x 50 Hz x 10 bit = 57500 bit/s of 57600")
    assert b.to_dict()["fits"] is True
