"""Regressions found by fault injection (hardware/emulators/faults/): the torque-off survives a
failing step, a lost or stale read-back is a comm failure rather than a refusal, and a reply of the
wrong length never becomes data."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from helpers import REPO_ROOT

from hardware.emulators.dynamixel_bus import DynamixelBusEmulator
from hardware.emulators.faults import RaisingBus
from hardware.errors import DeviceError
from hardware.servo import load_servo_config
from hardware.servo.dynamixel import (
    COMM_RX_CORRUPT,
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    DynamixelServoHand,
    SdkBus,
)

pytestmark = pytest.mark.usefixtures("dxl")  # tests/hardware/conftest.py


@pytest.fixture(scope="module")
def leap():
    return load_servo_config(REPO_ROOT / "configs" / "leap_hand.yaml")


@pytest.mark.parametrize("shutdown", ["broadcast", "confirm"])
def test_torque_off_survives_a_failing_step_of_the_shutdown(leap, shutdown):
    with DynamixelBusEmulator(range(16)) as emu:
        bus = RaisingBus(SdkBus(emu.port, leap.baudrate), shutdown=shutdown)
        with pytest.raises(RuntimeError, match="boom"):
            with DynamixelServoHand(leap, port=emu.port, bus=bus) as hand:
                hand.send(np.full(16, 0.1))
                assert all(emu.get(i, "torque_enable") for i in range(16))
                raise RuntimeError("boom")  # the with block's own exception is what propagates
        assert bus._raised  # the injected failure did hit the shutdown
        assert [emu.get(i, "torque_enable") for i in range(16)] == [0] * 16


def test_torque_possibly_on_is_a_device_error(leap):
    """Broadcast and confirmations both fail: say so, loudly."""
    four = dataclasses.replace(leap, joints=leap.joints[:4])
    with DynamixelBusEmulator(range(4)) as emu:
        bus = SdkBus(emu.port, leap.baudrate)
        with DynamixelServoHand(four, port=emu.port, bus=bus) as hand:
            hand.send(hand.command)

            def broken(*a, **k):
                raise OSError("port gone")

            bus.broadcast_write = broken
            bus.write = broken
            with pytest.raises(DeviceError, match="torque may still be on"):
                hand.disconnect()


class _LostModeReadBack(SdkBus):
    """The read-back of Operating Mode(11) after writing it goes unanswered (the servo accepted the
    mode; only its reply is lost): the first read of 11 per servo is answered, later ones time out."""

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.mode_reads: dict[int, int] = {}

    def read(self, dxl_id, address, size):
        if address == 11:
            self.mode_reads[dxl_id] = self.mode_reads.get(dxl_id, 0) + 1
            if self.mode_reads[dxl_id] > 1:
                return None, COMM_RX_TIMEOUT, 0
        return super().read(dxl_id, address, size)


def test_a_lost_operating_mode_read_back_is_not_a_refusal(leap):
    with DynamixelBusEmulator(range(16)) as emu:
        bus = _LostModeReadBack(emu.port, leap.baudrate, settle_s=0.0)
        with DynamixelServoHand(leap, port=emu.port, bus=bus) as hand:  # before: DeviceError at connect
            assert sorted(hand.dead_ids) == list(range(16))  # not configured: marked dead, retried later
            assert emu.get(0, "operating_mode") == 5  # the write did arrive
            assert hand.stats()["rx_timeouts"] >= 16


def test_a_short_reply_is_corrupt_not_data(leap):
    with DynamixelBusEmulator(range(2)) as emu:
        bus = SdkBus(emu.port, leap.baudrate)
        bus.open()
        try:
            data, comm = bus.sync_read(126, 10, [0, 1], False)
            assert comm == COMM_SUCCESS and len(data[0]) == 10
            group = next(iter(bus._sync_reads.values()))

            def stale_reply():  # what the SDK returns when a late 1-byte reply of servo 1 is taken
                group.data_dict[0] = [0] * 10
                group.data_dict[1] = [7]
                group.last_result = True
                return COMM_SUCCESS

            group.txRxPacket = stale_reply
            assert bus.sync_read(126, 10, [0, 1], False) == ({}, COMM_RX_CORRUPT)  # before: position −π
        finally:
            bus.close()


def test_after_a_timeout_the_next_transaction_lets_late_replies_land(leap):
    with DynamixelBusEmulator(range(2)) as emu:
        bus = SdkBus(emu.port, leap.baudrate, settle_s=0.02)
        bus.open()
        try:
            emu.kill(1)
            assert bus.ping(1)[1] == COMM_RX_TIMEOUT
            assert bus.ping(0)[1] == COMM_SUCCESS and bus.settles == 1
            assert bus.ping(0)[1] == COMM_SUCCESS and bus.settles == 1  # only right after a timeout
        finally:
            bus.close()
