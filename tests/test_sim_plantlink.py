"""The plant link v1 (tenslab/sim/plantlink.py): a firmware process's sensors and actuators over a Unix socket."""

import time

import numpy as np
import pytest
from _plantlink_client import PlantClient
from conftest import note

from tenslab.drivers import protocol
from tenslab.sim import SimConfig, channel_table
from tenslab.sim.plant import Plant
from tenslab.sim.plantlink import MAX_LINE, PlantLink


def _moved(plant, shift):
    """Neutral positions with every other channel moved by `shift` units (within range)."""
    units = plant.neutral.copy()
    units[::2] += shift
    lo = np.array([ch.lo for ch in plant.channels])
    hi = np.array([ch.hi for ch in plant.channels])
    return np.clip(np.round(units), lo, hi).astype(int)


@pytest.fixture
def served(six):
    with PlantLink(six, SimConfig(seed=3)) as link:
        client = PlantClient(link.path)
        assert client.request(f"HELLO robot=six-rod ch={six.n_edges}") == "OK robot=six-rod ch=24 imu=1 gnd=0"
        yield link, client
        client.close()


def test_the_link_reads_what_the_in_process_plant_reads(served, six):
    link, client = served
    config = SimConfig(seed=3)
    local = Plant(six, config, channel_table(six, config), 0.0)
    moving = [False] * six.n_edges
    moving[2] = True
    for step, shift in enumerate([0, 5000, -8000, 12000]):
        units = _moved(local, shift)
        remote = client.sense(100 * (step + 1), protocol.mask_to_hex(moving), units)
        here = local.sense(0.1 * (step + 1), moving, units)
        assert remote["len"].split(",") == here.lengths
        assert remote["cur"].split(",") == [str(c) for c in here.currents]
        assert remote["imu"].split(",") == [str(v) for v in here.imu]
        assert remote["jam"] == "0"
    lengths = np.array(remote["len"].split(","), float) * 1e-6
    assert np.all((lengths > 0.1) & (lengths < 0.5))  # edge lengths of a six-rod, not noise around zero


@pytest.mark.parametrize("physics", ["relax", "mujoco"])
def test_sense_round_trip(six, physics):
    """The figure docs/firmware.md quotes: a firmware senses every 20 ms, so a round trip must be far
    shorter. Wall time is the figure (noted); what is asserted is the CPU time the plant and this
    client spend per round trip (both in this process), which a loaded machine does not inflate."""
    with PlantLink(six, SimConfig(seed=2, physics=physics)) as link:
        client = PlantClient(link.path)
        client.request("HELLO robot=six-rod ch=24")
        units = link.plant.neutral.round().astype(int)
        cpu = time.process_time()
        for k in range(200):  # 4 s of firmware time, a SENSE every 20 ms, one channel creeping
            units[0] += 20
            client.sense(20 * k, "1", units)
        cpu_ms = (time.process_time() - cpu) / 200 * 1e3
        client.close()
    trips = np.array(client.round_trips[1:]) * 1e3
    median, p95 = float(np.median(trips)), float(np.percentile(trips, 95))
    note(f"plant link SENSE round trip ({physics}, six-rod, 24 ch, 200 SENSE 20 ms apart, one channel moving): "
         f"median {median:.2f} ms, 95th percentile {p95:.2f} ms; CPU {cpu_ms:.2f} ms per round trip")
    assert cpu_ms < 10.0


def test_a_jammed_channel_is_reported_until_freed(served, six):
    link, client = served
    units = link.plant.neutral.round().astype(int)
    moving = protocol.mask_to_hex([i == 4 for i in range(six.n_edges)])
    free = client.sense(50, moving, units)
    link.jam(4)
    jammed = client.sense(100, "0", units)  # held jammed also while not driven (the firmware stalls when it drives)
    link.jam(4, False)
    freed = client.sense(150, moving, units)
    assert (free["jam"], jammed["jam"], freed["jam"]) == ("0", "10", "0")


@pytest.mark.parametrize("line, reason", [
    (b"", "syntax"),
    (b"FROB 1 2", "unknown verb"),
    (b"HELLO", "syntax"),
    (b"HELLO robot=twelve-rod ch=24", "robot mismatch"),
    (b"HELLO robot=six-rod ch=23", "channel mismatch"),
    (b"SENSE 10 0", "syntax"),
    (b"SENSE 10 0 " + b" 250000" * 25, "syntax"),
    (b"SENSE x 0" + b" 250000" * 24, "t_ms"),
    (b"SENSE -5 0" + b" 250000" * 24, "range"),
    (b"SENSE 10 zz" + b" 250000" * 24, "mask"),
    (b"SENSE 10 1000000" + b" 250000" * 24, "mask"),
    (b"SENSE 10 0" + b" 25e4" * 24, "not an integer"),
    (b"SENSE 10 0" + b" 99999999" * 24, "range"),
    (b"SENSE 10 0 \xff\xfe", "charset"),
    (b"SENSE\t10\x07", "charset"),
    (b"BYE now", "syntax"),
])
def test_every_malformed_line_is_answered_er_and_the_plant_keeps_serving(served, line, reason):
    link, client = served
    reply = client.request(line)
    assert reply.startswith("ER ") and reason in reply, reply
    ok = client.sense(1000, "0", link.plant.neutral.round().astype(int))
    assert ok["jam"] == "0" and len(ok["len"].split(",")) == 24


def test_a_line_too_long_is_answered_once_and_the_next_line_works(served):
    link, client = served
    client.send_raw(b"S" * (3 * MAX_LINE) + b"\n")
    assert client.line().startswith("ER too-long")
    assert client.sense(10, "0", link.plant.neutral.round().astype(int))["jam"] == "0"


def test_sense_before_hello_time_backwards_and_a_second_firmware_are_refused(six):
    with PlantLink(six, SimConfig(seed=1)) as link:
        units = " ".join(str(int(u)) for u in link.plant.neutral.round())
        first = PlantClient(link.path)
        assert first.request(f"SENSE 10 0 {units}").startswith("ER no HELLO")
        assert first.request("HELLO robot=six-rod ch=24").startswith("OK")
        assert first.request(f"SENSE 500 0 {units}").startswith("OK")
        assert first.request(f"SENSE 400 0 {units}").startswith("ER time")
        second = PlantClient(link.path)
        assert second.line().startswith("ER busy")
        assert first.request("BYE") == "OK"
        assert first.sock.recv(10) == b""  # the plant closed the link
        again = PlantClient(link.path)  # a restarted firmware: its clock starts at 0 again
        assert again.request("HELLO robot=six-rod ch=24").startswith("OK")
        assert again.request(f"SENSE 0 0 {units}").startswith("OK")
        assert link.errors == 3


def test_the_mujoco_plant_reports_its_ground_contacts_and_stances(six):
    with PlantLink(six, SimConfig(seed=1, physics="mujoco")) as link:
        client = PlantClient(link.path)
        assert client.request("HELLO robot=six-rod ch=24").endswith("imu=1 gnd=1")
        units = link.plant.neutral.round().astype(int)
        for t_ms in range(0, 200, 20):
            reading = client.sense(t_ms, "0", units)
        base = sum(1 << n for n in link.plant.twin.start_base)
        assert int(reading["gnd"], 16) & base == base  # it stands on its start polygon
        count, _, history = reading["gndh"].partition(":")
        assert int(count) >= 1 and history.split(",")[-1] == reading["gnd"]
        client.close()
