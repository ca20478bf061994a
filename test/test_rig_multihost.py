"""A rig split over two hosts (issue 8): valves on one, the CAN bridge and the ECU on the other.

The two "hosts" are network namespaces joined by a veth pair with link-local
addresses (:func:`netns.two_hosts`), made and removed by the test: host A
runs ``brake_valve_node`` and ``ehpv_node``, host B one process holding the
CAN bridge node and an ECU emulator on python-can's in-process ``virtual``
bus (this file, run as a script). DDS finds its way over the veth with
``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` (``ROS_LOCALHOST_ONLY`` unset), on a
domain of the test's own.

Fast DDS is limited to its UDPv4 transport: both namespaces share this
machine's /dev/shm, and real hosts never do. (Measured with the default
transports too: about one packet per published message crossed the veth;
the limit keeps it so should Fast DDS ever take the shared-memory path.)

Run by hand as host B (what the test does)::

    env -u ROS_LOCALHOST_ONLY ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET ROS_DOMAIN_ID=N \
        ip netns exec NS .venv/bin/python test/test_rig_multihost.py --mapping M.yaml --channel C
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

BRAKE, EHPV = "/hostA/brake", "/hostA/ehpv"
INCH = 0.0254
PSI = 6894.76
EHPV_CURRENT = 1.5  # A: the top of the demo's steps; with the default 1.5 MPa across it, it flows
TIMEOUT_S = 60.0  # discovery across the veth takes seconds; generous, never asserted on


# -- host B: CAN bridge + ECU in one process (the virtual bus exists in one process only) ---------------
def host_b(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description="host B of test_rig_multihost: bridge + ECU on a virtual bus")
    p.add_argument("--mapping", required=True)
    p.add_argument("--channel", required=True)
    p.add_argument("--timeout", type=float, default=TIMEOUT_S)
    args = p.parse_args(argv)

    import can

    from valve_emulators.can.ecu import EcuEmulator
    from valve_emulators.can.mapping import load
    from valve_emulators.nodes.can_bridge_node import BridgeThread

    result: dict = {"pid": os.getpid(), "netns": os.readlink("/proc/self/ns/net")}
    t0 = time.monotonic()
    bridge = BridgeThread(interface="virtual", channel=args.channel, mapping_file=args.mapping)
    bus = can.Bus(interface="virtual", channel=args.channel)
    ecu = EcuEmulator(bus, load(args.mapping))

    def live(r: object) -> bool:
        return not r.stale and not r.fault

    def snapshot(ns: str) -> dict | None:
        r = ecu.latest(ns)
        return None if r is None else {"values": r.values, "stale": r.stale, "fault": r.fault}

    try:
        ecu.start()
        result["live"] = all(ecu.wait_status(ns, live, args.timeout) for ns in (BRAKE, EHPV))
        result["live_after_s"] = time.monotonic() - t0
        result["before"] = {ns: snapshot(ns) for ns in (BRAKE, EHPV)}
        if result["live"]:
            p0 = ecu.latest(BRAKE).values["delivery_pressure"]
            q0 = ecu.latest(EHPV).values["flow"]
            ecu.set(BRAKE, pedal_travel=0.2 * INCH)
            ecu.set(EHPV, solenoid_current=EHPV_CURRENT)
            result["brake_applied"] = ecu.wait_status(
                BRAKE, lambda r: live(r) and r.values["delivery_pressure"] > p0 + 10.0 * PSI, args.timeout)
            result["ehpv_opened"] = ecu.wait_status(
                EHPV, lambda r: live(r) and r.values["flow"] > q0 + 1.0e-5, args.timeout)
        result["after"] = {ns: snapshot(ns) for ns in (BRAKE, EHPV)}
        result["status_frames"] = {ns: ecu.stats[ns].status_frames for ns in (BRAKE, EHPV)}
        result["status_errors"] = {ns: ecu.stats[ns].status_errors for ns in (BRAKE, EHPV)}
        result["bridge_valid"] = bridge.bridge.counters()["valid"]
    finally:
        ecu.close()
        bus.shutdown()
        bridge.stop()
    print("RESULT " + json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(host_b(sys.argv[1:]))


# -- the test ------------------------------------------------------------------------------------------
pytestmark = [pytest.mark.ros, pytest.mark.slow]  # starts ROS node processes: not in tools/test --fast
rclpy = pytest.importorskip("rclpy")

import yaml  # noqa: E402
from netns import Host, can_make_namespaces, two_hosts  # noqa: E402

from valve_emulators.can.mapping import load  # noqa: E402
from valve_emulators.testing import node_command  # noqa: E402


def own_domain() -> str:
    """A domain of this test's own, never the test session's (which is 1-100 unless CI sets it)."""
    session = os.environ.get("ROS_DOMAIN_ID", "")
    for k in range(100):
        domain = str(101 + (os.getpid() + k) % 100)
        if domain != session:
            return domain
    raise AssertionError("unreachable")


def link_packets(host: Host) -> dict[str, dict[str, int]]:
    """rx/tx packets of every non-loopback link of ``host``'s namespace."""
    out = subprocess.run(["ip", "-n", host.netns, "-j", "-s", "link", "show"], check=True,
                         capture_output=True, text=True).stdout
    return {link["ifname"]: {"rx": link["stats64"]["rx"]["packets"], "tx": link["stats64"]["tx"]["packets"]}
            for link in json.loads(out) if link.get("link_type") != "loopback"}


def netns_of(pid: int) -> str:
    return os.readlink(f"/proc/{pid}/ns/net")


def netns_inode(host: Host) -> str:
    return f"net:[{os.stat(f'/run/netns/{host.netns}').st_ino}]"


def stop(proc: subprocess.Popen, timeout: float = 15.0) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def test_a_rig_split_over_two_hosts_runs_over_the_link_between_them(tmp_path):
    if not can_make_namespaces():
        pytest.skip("cannot make network namespaces here (needs root and iproute2's `ip netns`)")
    domain = own_domain()
    base = load()
    data = yaml.safe_load(base.path.read_text())
    data.update(dbc=str(base.dbc_path), instances=[{"namespace": BRAKE, "valve": "brake_valve"},
                                                   {"namespace": EHPV, "valve": "ehpv"}])
    mapping = tmp_path / "mapping.yaml"
    mapping.write_text(yaml.safe_dump(data))
    own_netns = netns_of(os.getpid())
    nodes: list[tuple[subprocess.Popen, Path]] = []
    with two_hosts() as (a, b):
        env_a = dict(a.env(domain), PYTHONUNBUFFERED="1", FASTDDS_BUILTIN_TRANSPORTS="UDPv4")
        env_b = dict(b.env(domain), PYTHONUNBUFFERED="1", FASTDDS_BUILTIN_TRANSPORTS="UDPv4")
        links_before = link_packets(a)
        try:
            for exe, ns, extra in (("brake_valve_node", BRAKE, []),
                                   ("ehpv_node", EHPV, ["-p", "model:=reduced"])):  # lighter on a shared CPU
                log = tmp_path / f"{exe}.log"
                with log.open("w") as fh:
                    nodes.append((subprocess.Popen(
                        a.command(node_command(exe) + ["--ros-args", "-r", f"__ns:={ns}", *extra]),
                        env=env_a, stdout=fh, stderr=subprocess.STDOUT), log))
            ecu = subprocess.Popen(
                b.command([sys.executable, str(Path(__file__).resolve()), "--mapping", str(mapping),
                           "--channel", f"multihost-{os.getpid()}"]),
                env=env_b, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            try:
                output, _ = ecu.communicate(timeout=4 * TIMEOUT_S)
            except subprocess.TimeoutExpired:
                ecu.kill()
                output, _ = ecu.communicate()
            node_netns = [netns_of(p.pid) for p, _ in nodes if p.poll() is None]
            links_after = link_packets(a)
        finally:
            for p, _ in nodes:
                stop(p)
        logs = "\n".join(f"--- {log.name}\n{log.read_text()[-2000:]}" for _, log in nodes)
        lines = [ln for ln in output.splitlines() if ln.startswith("RESULT ")]
        assert ecu.returncode == 0 and lines, f"host B:\n{output[-4000:]}\n{logs}"
        r = json.loads(lines[-1][len("RESULT "):])
        why = f"{json.dumps(r, indent=1)}\n{logs}"

        # the valves on host A answer the ECU on host B: live status frames that follow the commands
        assert r["live"], "no live (not stale, not fault) status of both valves on host B\n" + why
        assert r["brake_applied"], "the pedal step did not raise the delivery pressure by 10 psi\n" + why
        assert r["ehpv_opened"], "the solenoid current did not make the EHPV flow\n" + why
        assert all(n == 0 for errs in r["status_errors"].values() for n in errs.values()), why
        assert all(r["bridge_valid"][ns] > 0 for ns in (BRAKE, EHPV)), why

        # ... through the veth, and every process stayed in its namespace
        assert links_before.keys() == links_after.keys() and len(links_after) == 1, (links_before, links_after)
        for dev, after in links_after.items():
            assert after["tx"] > links_before[dev]["tx"] and after["rx"] > links_before[dev]["rx"], \
                (links_before, links_after)
        assert len(node_netns) == 2, "a valve node died\n" + logs
        assert node_netns == [netns_inode(a)] * 2 and r["netns"] == netns_inode(b), (node_netns, r["netns"])
        assert own_netns not in (*node_netns, r["netns"])
