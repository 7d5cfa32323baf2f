"""Two concurrent test suites do not hear each other (test/dds_domain.py): the same module run twice at once gets two
domains, and a publisher/subscriber pair on each does not receive the other's messages, while a third process put on
the first suite's domain does meet it (the check can fail: the wire works, only the domains keep the suites apart)."""
import fcntl
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import dds_domain
from dds_domain import DOMAINS, DomainLease, preferred_domain

HERE = Path(__file__).resolve().parent

# One "suite": leases the domain of module SUITE as the ros_domain fixture does (or takes the one forced on it),
# prints it, then publishes its tag on a topic that it also subscribes to, until the stop file appears.
SUITE_SCRIPT = r"""
import os, sys, time
sys.path.insert(0, sys.argv[1])
from dds_domain import DomainLease
name, tag, forced, stop, peer = sys.argv[2:7]
with DomainLease(name) as lease:
    domain = lease.id if forced == "-" else int(forced)
    print("domain", domain, flush=True)
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("dds_isolation_" + tag, context=ctx)
    heard = set()
    node.create_subscription(String, "/dds_isolation/chatter", lambda m: heard.add(m.data), 50)
    pub = node.create_publisher(String, "/dds_isolation/chatter", 50)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    told, deadline = False, time.monotonic() + 20.0
    while not os.path.exists(stop) and time.monotonic() < deadline:
        pub.publish(String(data=tag))
        ex.spin_once(timeout_sec=0.02)
        if peer in heard and not told:
            print("met", peer, flush=True)
            told = True
    print("heard", ",".join(sorted(heard)), flush=True)
    node.destroy_node()
    rclpy.try_shutdown(context=ctx)
"""


class _Suite:
    """One suite's process and the lines it has printed so far (read by a thread)."""

    def __init__(self, name, tag, stop, forced="-", peer="-"):
        env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen([sys.executable, "-c", SUITE_SCRIPT, str(HERE), name, tag, str(forced),
                                      str(stop), peer], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True)
        self.lines = []
        self.reader = threading.Thread(target=lambda: self.lines.extend(self.proc.stdout), daemon=True)
        self.reader.start()

    def line(self, prefix, timeout):
        """What follows ``prefix`` on the first line that starts with it (within ``timeout`` s), or None."""
        deadline = time.monotonic() + timeout
        while True:
            for ln in list(self.lines):
                if ln.startswith(prefix + " ") or ln.rstrip() == prefix:
                    return ln[len(prefix):].strip()
            if time.monotonic() > deadline or (self.proc.poll() is not None and not self.reader.is_alive()):
                return None
            time.sleep(0.05)

    def close(self):
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)
        self.reader.join(timeout=5)


def test_the_module_domain_is_a_stable_hash_clear_of_the_hand_picked_ones():
    names = [f"test_{k}" for k in range(300)]
    got = {n: preferred_domain(n) for n in names}
    assert all(d in DOMAINS for d in got.values())
    assert not {42, *range(60, 90)} & set(DOMAINS) and max(DOMAINS) <= 101
    assert got == {n: preferred_domain(n) for n in names}          # no PYTHONHASHSEED in it: the same every run
    assert len(set(got.values())) > 0.9 * len(DOMAINS)             # spread over the range


def test_a_domain_held_elsewhere_or_used_before_in_this_run_is_skipped(monkeypatch, tmp_path):
    monkeypatch.setattr(dds_domain, "LOCK_DIR", tmp_path)
    monkeypatch.setattr(dds_domain, "_used", set())
    monkeypatch.setattr(dds_domain, "_current", None)
    name = "test_dds_isolation_probe"
    d0 = preferred_domain(name)
    other = os.open(tmp_path / f"{d0}.lock", os.O_RDWR | os.O_CREAT)  # another suite holds the module's domain
    fcntl.flock(other, fcntl.LOCK_EX)
    try:
        with DomainLease(name) as a:
            assert a.id != d0 and os.environ["ROS_DOMAIN_ID"] == str(a.id) == dds_domain.ros_env()["ROS_DOMAIN_ID"]
            assert dds_domain.domain_id() == a.id and a.domain(1) not in (d0, a.id)
            held = a.id
        assert os.environ.get("ROS_DOMAIN_ID") != str(held)          # the environment is given back
    finally:
        os.close(other)
    with DomainLease(name) as b:                                     # free again, but this run has used `held`
        assert b.id == d0 and held not in b.ids


def test_two_concurrent_suites_do_not_hear_each_other(tmp_path):
    stop = tmp_path / "stop"
    name = "test_dds_isolation_suite"            # the same module in two runs at once
    suites = []
    try:
        a = _Suite(name, "A", stop, peer="C")
        b = _Suite(name, "B", stop)
        suites += [a, b]
        da, db = a.line("domain", 20.0), b.line("domain", 20.0)
        assert da and db and da != db, (da, db, a.lines, b.lines)
        c = _Suite("test_dds_isolation_control", "C", stop, forced=da, peer="A")   # a listener put on A's domain
        suites.append(c)
        assert a.line("met", 25.0) is not None and c.line("met", 25.0) is not None, ("A and C never met",
                                                                                      a.lines, c.lines)
        time.sleep(1.0)                          # B has been on the wire all along: ample time to be heard if leaked
        stop.touch()
        heard = {tag: set(filter(None, (s.line("heard", 15.0) or "").split(","))) for tag, s in zip("ABC", suites)}
    finally:
        stop.touch()
        for s in suites:
            s.close()
    assert heard["A"] == {"A", "C"} and heard["C"] == {"A", "C"}, heard
    assert heard["B"] == {"B"}, heard
