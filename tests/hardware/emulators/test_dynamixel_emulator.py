"""The DYNAMIXEL Protocol 2.0 codec and bus emulator, checked against the ROBOTIS e-manual's example
packets, hand-built packets and the unmodified dynamixel-sdk talking over a pseudo-terminal."""

from __future__ import annotations

import math
import random
import time

import pytest

from hardware.emulators.dynamixel_bus import DynamixelBusEmulator, FaultConfig, parse_ids
from hardware.servo import protocol2 as P
from hardware.servo import xseries as X

# The codec and the emulator are plain Python; the tests that check them against the unmodified
# dynamixel-sdk take the ``dxl`` fixture (tests/hardware/conftest.py), which skips without it.

# Example packets of the Protocol 2.0 e-manual (ID 1, an XM430-W210 with firmware 38).
DOC_PING = "FF FF FD 00 01 03 00 01 19 4E"
DOC_PING_STATUS = "FF FF FD 00 01 07 00 55 00 06 04 26 65 5D"  # model 1030, firmware 0x26
DOC_READ = "FF FF FD 00 01 07 00 02 84 00 04 00 1D 15"  # read 4 bytes at 132
DOC_READ_STATUS = "FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0"  # present position 166
DOC_WRITE = "FF FF FD 00 01 09 00 03 74 00 00 02 00 00 CA 89"  # goal position 512
DOC_WRITE_STATUS = "FF FF FD 00 01 04 00 55 00 A1 0C"
DOC_SYNC_WRITE = "FF FF FD 00 FE 11 00 83 74 00 04 00 01 96 00 00 00 02 AA 00 00 00 82 87"
DOC_SYNC_READ = "FF FF FD 00 FE 09 00 82 84 00 04 00 01 02 CE FA"
DOC_PACKETS = [DOC_PING, DOC_PING_STATUS, DOC_READ, DOC_READ_STATUS, DOC_WRITE, DOC_WRITE_STATUS]
DOC_PACKETS += [DOC_SYNC_WRITE, DOC_SYNC_READ]


def h(text: str) -> bytes:
    return bytes.fromhex(text)


def crc_bitwise(data: bytes) -> int:
    """CRC-16 poly 0x8005, init 0, MSB first, one bit at a time (no table)."""
    crc = 0
    for b in data:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


# --- codec ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("text", DOC_PACKETS)
def test_crc_of_documented_packets(text, dxl):
    pkt = h(text)
    want = pkt[-2] | pkt[-1] << 8
    assert P.crc16(pkt[:-2]) == want
    assert crc_bitwise(pkt[:-2]) == want
    assert dxl.Protocol2PacketHandler().updateCRC(0, list(pkt), len(pkt) - 2) == want


def test_crc_matches_bitwise_reference_and_continues():
    rng = random.Random(3)
    for _ in range(200):
        data = bytes(rng.randrange(256) for _ in range(rng.randint(0, 64)))
        assert P.crc16(data) == crc_bitwise(data)
        k = len(data) // 2
        assert P.crc16(data[k:], P.crc16(data[:k])) == P.crc16(data)


def test_build_reproduces_documented_packets():
    assert P.build_packet(1, P.INST_PING) == h(DOC_PING)
    assert P.build_packet(1, P.INST_READ, h("84 00 04 00")) == h(DOC_READ)
    assert P.build_packet(1, P.INST_WRITE, h("74 00 00 02 00 00")) == h(DOC_WRITE)
    assert P.build_status(1, 0, h("06 04 26")) == h(DOC_PING_STATUS)
    params = h("74 00 04 00 01 96 00 00 00 02 AA 00 00 00")
    assert P.build_packet(0xFE, P.INST_SYNC_WRITE, params) == h(DOC_SYNC_WRITE)


def test_byte_stuffing_hand_built_packet(dxl):
    # WRITE to ID 1, address 116, data FF FF FD 00: the FD after FF FF gets a second FD.
    pkt = P.build_packet(1, P.INST_WRITE, h("74 00 FF FF FD 00"))
    body = h("03 74 00 FF FF FD FD 00")  # stuffed INST + PARAMS
    head = h("FF FF FD 00 01") + bytes([len(body) + 2, 0])
    crc = crc_bitwise(head + body)
    assert pkt == head + body + bytes([crc & 0xFF, crc >> 8])
    # The SDK's own sender stuffs identically.
    raw = list(head) + list(h("03 74 00 FF FF FD 00")) + [0, 0]
    raw[5] = 9
    sdk = dxl.Protocol2PacketHandler().addStuffing(raw)
    assert bytes(sdk[:-2]) == pkt[:-2]
    assert P.unstuff(body) == h("03 74 00 FF FF FD 00")
    assert P.stuff(h("FF FF FD FF FF FD")) == h("FF FF FD FD FF FF FD FD")
    rng = random.Random(0)
    for _ in range(300):
        b = bytes(rng.choice((0xFF, 0xFD, 0x00)) for _ in range(rng.randint(0, 24)))
        assert P.unstuff(P.stuff(b)) == b
        s = P.stuff(b)  # every FF FF FD on the wire is followed by the stuffed FD
        assert all(s[i + 3 : i + 4] == b"\xfd" for i in range(len(s) - 2) if s[i : i + 3] == b"\xff\xff\xfd")


def test_parser_resyncs_on_garbage_split_feeds_and_bad_crc():
    parser = P.PacketParser()
    good = P.build_packet(7, P.INST_WRITE, h("74 00 FF FF FD 00"))
    bad = bytearray(P.build_packet(3, P.INST_PING))
    bad[-1] ^= 0xFF
    stream = b"\x00\xff\x12\xff\xff" + good + bytes(bad) + b"\xff\xfd" + good
    got = []
    for i in range(len(stream)):  # one byte at a time
        got += parser.feed(stream[i : i + 1])
    assert [(p.id, p.instruction, p.crc_ok) for p in got] == [(7, 3, True), (3, 1, False), (7, 3, True)]
    assert got[0].params == h("74 00 FF FF FD 00")
    assert parser.crc_errors == 1


def test_fault_and_id_parsing():
    f = FaultConfig.parse("drop=0.1,crc=0.02,dead=3:7,latency_ms=2,seed=9")
    assert (f.drop_rate, f.crc_error_rate, f.dead_ids, f.latency_s, f.seed) == (0.1, 0.02, {3, 7}, 0.002, 9)
    assert parse_ids("0-3,7,9-10") == [0, 1, 2, 3, 7, 9, 10]
    with pytest.raises(Exception, match="faults"):
        FaultConfig.parse("drop=2")
    with pytest.raises(Exception, match="ids"):
        parse_ids("300")


# --- emulator without the pty --------------------------------------------------------------------
def test_emulator_answers_the_documented_examples_byte_for_byte():
    with DynamixelBusEmulator([1], model="XM430-W210", check_baud=False) as emu:
        emu.servo(1).table[6] = 0x26  # the manual's firmware version
        [(_, ping)] = emu.process(h(DOC_PING))
        assert ping == h(DOC_PING_STATUS)
        emu.set_position(1, 166)
        [(_, read)] = emu.process(h(DOC_READ))
        assert read == h(DOC_READ_STATUS)
        [(_, write)] = emu.process(h(DOC_WRITE))
        assert write == h(DOC_WRITE_STATUS)
        assert emu.get(1, "goal_position") == 512
        assert emu.process(h(DOC_SYNC_WRITE)) == []  # no reply; ID 2 is not on this bus
        assert emu.get(1, "goal_position") == 150


def test_emulator_control_table_rules():
    with DynamixelBusEmulator([1], check_baud=False) as emu:

        def err(params: bytes, inst: int = P.INST_WRITE) -> int:
            [(_, raw)] = emu.process(P.build_packet(1, inst, params))
            [pkt] = P.PacketParser().feed(raw)
            return pkt.error

        assert err(P.u16(0) + P.u16(1)) == P.ERR_ACCESS  # model number is read-only
        assert err(P.u16(15) + b"\x00") == P.ERR_ACCESS  # reserved address
        assert err(P.u16(64) + b"\x02") == P.ERR_DATA_RANGE  # torque enable is 0/1
        assert err(P.u16(102) + P.le_bytes(5000, 2)) == P.ERR_DATA_LIMIT  # above Current Limit(38)
        assert err(P.u16(11) + b"\x05") == 0  # EEPROM with torque off: fine
        assert err(P.u16(64) + b"\x01") == 0
        assert err(P.u16(11) + b"\x03") == P.ERR_ACCESS  # EEPROM with torque on: refused
        assert emu.get(1, "operating_mode") == 5
        assert err(P.u16(0) + P.u16(2000), P.INST_READ) == P.ERR_ACCESS  # beyond the table
        assert err(b"", 0x77) == P.ERR_INSTRUCTION
        assert len(emu.process(P.build_packet(1, P.INST_REBOOT))) == 1
        assert (
            emu.get(1, "torque_enable") == 0 and emu.get(1, "operating_mode") == 5
        )  # RAM reset, EEPROM kept


def test_first_order_dynamics_follow_the_goal():
    tau = 0.05
    with DynamixelBusEmulator([1], check_baud=False, time_constant_s=tau) as emu:
        s = emu.servo(1)
        t0 = time.monotonic()
        s.write(64, b"\x01", t0)
        s.write(116, P.le_bytes(3048, 4), t0)  # 1000 ticks away
        for dt in (0.01, 0.05, 0.1):
            s.update(t0 + dt)
            assert s.get("present_position") == pytest.approx(3048 - 1000 * math.exp(-dt / tau), abs=1)
        s.update(t0 + 0.1 + 1e-3)
        v_expect = 1000 / tau * math.exp(-0.1 / tau)  # ticks/s
        assert s.get("present_velocity") * X.VELOCITY_UNIT_RPM * 4096 / 60 == pytest.approx(
            v_expect, rel=0.05
        )
        s.write(64, b"\x00", t0 + 0.2)
        s.update(t0 + 1.0)  # torque off: the shaft stays where it was
        assert s.get("present_position") == pytest.approx(3048 - 1000 * math.exp(-0.2 / tau), abs=1)
        assert s.get("present_velocity") == 0


# --- the unmodified SDK over the pty ------------------------------------------------------------------
@pytest.fixture
def bus(dxl):
    emu = DynamixelBusEmulator([1, 2, 3, 7], return_delay_time=0)
    emu.start()
    port = dxl.PortHandler(emu.port)
    assert port.openPort() and port.setBaudRate(4_000_000)
    yield emu, port, dxl.PacketHandler(2.0)
    port.closePort()
    emu.stop()


def test_sdk_ping_read_write_round_trip(bus, dxl):
    emu, port, ph = bus
    model, comm, err = ph.ping(port, 3)
    assert (model, comm, err) == (1240, dxl.COMM_SUCCESS, 0)
    comm, err = ph.write2ByteTxRx(port, 3, 102, 321)
    assert (comm, err) == (dxl.COMM_SUCCESS, 0)
    assert ph.read2ByteTxRx(port, 3, 102) == (321, dxl.COMM_SUCCESS, 0)
    assert emu.get(3, "goal_current") == 321
    assert ph.write1ByteTxRx(port, 3, 64, 1) == (dxl.COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 3, 11, 5)[1] == P.ERR_ACCESS  # EEPROM while torque is on
    assert ph.read4ByteTxRx(port, 3, 132) == (2048, dxl.COMM_SUCCESS, 0)
    data, found = ph.broadcastPing(port)
    assert found == dxl.COMM_SUCCESS and {k: v[0] for k, v in data.items()} == dict.fromkeys(
        [1, 2, 3, 7], 1240
    )


def test_sdk_sync_and_bulk_round_trips(bus, dxl):
    emu, port, ph = bus
    goals = {1: 100, 2: 4000, 3: -5, 7: -131073}  # -131073 = FF FF FD FF: needs byte stuffing
    sw = dxl.GroupSyncWrite(port, ph, 116, 4)
    for i, v in goals.items():
        assert sw.addParam(i, list(P.le_bytes(v, 4)))
    assert sw.txPacket() == dxl.COMM_SUCCESS
    # Position mode (3) keeps goals within 0…4095: the out-of-range ones were refused.
    ph.ping(port, 1)  # a round trip: the emulator has handled everything sent before it
    assert [emu.get(i, "goal_position") for i in goals] == [100, 4000, 2048, 2048]
    for i in goals:  # extended position mode (4) allows ±1,048,575
        assert ph.write1ByteTxRx(port, i, 11, 4) == (dxl.COMM_SUCCESS, 0)
    assert sw.txPacket() == dxl.COMM_SUCCESS
    sr = dxl.GroupSyncRead(port, ph, 116, 4)
    for i in goals:
        sr.addParam(i)
    assert sr.txRxPacket() == dxl.COMM_SUCCESS
    assert {i: X.to_signed(sr.getData(i, 116, 4), 4) for i in goals} == goals
    assert {i: emu.get(i, "goal_position") for i in goals} == goals
    assert sr.fastSyncRead() == dxl.COMM_SUCCESS
    assert {i: X.to_signed(sr.getData(i, 116, 4), 4) for i in goals} == goals
    bw = dxl.GroupBulkWrite(port, ph)
    assert bw.addParam(1, 102, 2, list(P.le_bytes(200, 2))) and bw.addParam(2, 65, 1, [1])
    assert bw.txPacket() == dxl.COMM_SUCCESS
    br = dxl.GroupBulkRead(port, ph)
    assert br.addParam(1, 102, 2) and br.addParam(2, 65, 1) and br.addParam(3, 0, 2)
    assert br.txRxPacket() == dxl.COMM_SUCCESS
    assert (br.getData(1, 102, 2), br.getData(2, 65, 1), br.getData(3, 0, 2)) == (200, 1, 1240)
    assert br.fastBulkRead() == dxl.COMM_SUCCESS
    assert (br.getData(1, 102, 2), br.getData(2, 65, 1), br.getData(3, 0, 2)) == (200, 1, 1240)


def test_sdk_reg_write_action_and_id_change(bus, dxl):
    emu, port, ph = bus
    assert ph.regWriteTxRx(port, 2, 102, 2, list(P.le_bytes(77, 2))) == (dxl.COMM_SUCCESS, 0)
    assert emu.get(2, "goal_current") != 77 and emu.get(2, "registered_instruction") == 1
    ph.action(port, 0xFE)
    assert ph.read2ByteTxRx(port, 2, 102)[0] == 77
    assert ph.write1ByteTxRx(port, 7, 7, 9) == (dxl.COMM_SUCCESS, 0)  # ID 7 → 9 (torque off)
    assert ph.ping(port, 9)[:2] == (1240, dxl.COMM_SUCCESS)
    assert ph.ping(port, 7)[1] == dxl.COMM_RX_TIMEOUT


def test_servos_ignore_a_host_at_the_wrong_baud_rate(bus, dxl):
    _, port, ph = bus
    assert port.setBaudRate(57600)
    assert ph.ping(port, 1)[1] == dxl.COMM_RX_TIMEOUT
    assert port.setBaudRate(4_000_000)
    assert ph.ping(port, 1)[1] == dxl.COMM_SUCCESS


def test_host_packet_with_bad_crc_gets_crc_error_status(bus):
    emu, port, _ = bus
    bad = bytearray(P.build_packet(2, P.INST_PING))
    bad[-2] ^= 0x01
    port.clearPort()
    port.writePort(bytes(bad))
    raw, deadline = b"", time.monotonic() + 1.0
    while len(raw) < 11 and time.monotonic() < deadline:
        raw += port.readPort(64)
    [pkt] = P.PacketParser().feed(raw)
    assert (pkt.id, pkt.instruction, pkt.error) == (2, P.INST_STATUS, P.ERR_CRC)
    assert emu.stats()["rx_crc_errors"] == 1


# --- faults ------------------------------------------------------------------------------------------------
def test_dropped_reply_is_an_sdk_timeout(bus, dxl):
    emu, port, ph = bus
    emu.faults.drop_rate = 1.0
    t = time.perf_counter()
    assert ph.ping(port, 1)[1] == dxl.COMM_RX_TIMEOUT
    assert time.perf_counter() - t > 0.02  # the SDK waited for its timeout (~34 ms)
    emu.faults.drop_rate = 0.0
    assert ph.ping(port, 1)[1] == dxl.COMM_SUCCESS
    assert emu.stats()["replies_dropped"] == 1


def test_corrupted_crc_is_detected(bus, dxl):
    emu, port, ph = bus
    emu.faults.crc_error_rate = 1.0
    assert ph.ping(port, 1)[1] == dxl.COMM_RX_CORRUPT
    assert ph.read4ByteTxRx(port, 1, 132)[1] == dxl.COMM_RX_CORRUPT
    emu.faults.crc_error_rate = 0.0
    assert ph.read4ByteTxRx(port, 1, 132) == (2048, dxl.COMM_SUCCESS, 0)


def test_dead_id_is_silent_and_the_others_answer(bus, dxl):
    emu, port, ph = bus
    emu.kill(2)
    assert ph.ping(port, 2)[1] == dxl.COMM_RX_TIMEOUT
    assert [ph.ping(port, i)[1] for i in (1, 3, 7)] == [dxl.COMM_SUCCESS] * 3
    sr = dxl.GroupSyncRead(port, ph, 132, 4)
    for i in (1, 2, 3):
        sr.addParam(i)
    assert sr.txRxPacket() != dxl.COMM_SUCCESS  # the SDK's sync read fails as a whole
    assert sr.fastSyncRead() != dxl.COMM_SUCCESS  # the fast chain is cut short
    sr.removeParam(2)
    assert sr.txRxPacket() == dxl.COMM_SUCCESS
    emu.revive(2)
    assert ph.ping(port, 2)[1] == dxl.COMM_SUCCESS


def test_latency_delays_replies_and_garbage_is_skipped(bus, dxl):
    emu, port, ph = bus
    emu.faults.latency_s = 0.01
    t = time.perf_counter()
    assert ph.ping(port, 1)[1] == dxl.COMM_SUCCESS
    assert time.perf_counter() - t >= 0.01
    emu.faults.latency_s = 0.08  # longer than the SDK's ~34 ms timeout
    assert ph.ping(port, 1)[1] == dxl.COMM_RX_TIMEOUT
    emu.faults.latency_s = 0.0
    time.sleep(0.1)  # let the late reply arrive; the next transaction flushes it
    emu.faults.garbage_rate = 1.0
    ok = sum(ph.read4ByteTxRx(port, 1, 132)[1] == dxl.COMM_SUCCESS for _ in range(20))
    assert ok >= 18 and emu.stats()["garbage_sent"] >= 20  # noise before the header is skipped
