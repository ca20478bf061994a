"""The valve node's publish thread: a failing publication is counted and reported, never silent."""

from __future__ import annotations

import time

import pytest

pytestmark = pytest.mark.ros  # starts ROS nodes: not in tools/test --fast
rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402

from valve_emulators.nodes.valve_node import ValveNode  # noqa: E402


class _BrokenPublisher:
    def publish(self, msg) -> None:
        raise RuntimeError("middleware refused the sample")

    def get_subscription_count(self) -> int:
        return 1  # someone listens: the node publishes to it


class _Capture:
    def __init__(self) -> None:
        self.arrays = []

    def publish(self, msg) -> None:
        self.arrays.append(msg)


@pytest.fixture
def node():
    context = rclpy.Context()
    rclpy.init(context=context)
    node = ValveNode("brake_valve", context=context)
    yield node
    node.destroy_node()
    rclpy.shutdown(context=context)


def test_nothing_is_published_while_nobody_subscribes(node):
    """An idle node with nobody listening costs its model only: no samples reach the publish thread."""
    time.sleep(0.5)
    assert not any(node._pubs.live) and node.runtime.on_publish is None
    node._pubs.pubs[0] = _BrokenPublisher()  # a subscriber appears (the node notices within a second)
    node._pubs.refresh()
    deadline = time.monotonic() + 10.0
    while node.publish_errors == 0 and time.monotonic() < deadline:
        time.sleep(0.02)
    assert node.publish_errors > 0 and node.runtime.on_publish is not None


def test_a_publish_error_is_counted_reported_and_the_thread_lives_on(node):
    assert node._pub_thread.is_alive()
    pub = node._pubs.pubs[0]
    node._pubs.pubs[0] = _BrokenPublisher()
    node._pubs.refresh()  # (the once-a-second refresh does this for a real subscriber)
    deadline = time.monotonic() + 30.0
    while node.publish_errors < 3 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert node.publish_errors >= 3, "the broken publisher was never called"
    assert node._pub_thread.is_alive(), "the publish thread died on a publish error"
    capture = _Capture()
    node._diag_pub = capture
    node._publish_diagnostics()
    status = capture.arrays[-1].status[0]
    values = {kv.key: kv.value for kv in status.values}
    assert status.level == DiagnosticStatus.ERROR
    assert int(values["publish_errors"]) >= 3 and "middleware refused" in values["last_publish_error"]
    assert "failed to publish" in status.message
    # a working publisher again: the count stops growing
    node._pubs.pubs[0] = pub
    node._pubs.refresh()
    time.sleep(0.2)
    n = node.publish_errors
    time.sleep(0.5)
    assert node.publish_errors == n


def test_the_output_publishers_add_no_waitables_to_the_executor(node):
    """rclpy gives a publisher two event handlers by default; the executor rebuilds each into its wait set
    at every wake (for six nodes in one process: 166 of 212 waitables). The output publishers carry none."""
    assert len(node._pubs.pubs) == len(node.runtime.model.output_names()) + 1  # one per output, the vector
    assert all(not p.event_handlers for p in node._pubs.pubs)
    assert len(list(node.waitables)) <= 12, [type(w).__name__ for w in node.waitables]
