"""One rclpy node beside one zenoh :class:`~services.common.bus.Node`, for the bridge and the ROS 2 robot.

rclpy is initialised, the zenoh node opened (SIGINT/SIGTERM stop it), an rclpy node spun by a
multi-threaded executor on a daemon thread (action goals and parameter sets block while they ask
zenoh, so one thread per concurrent call); on exit everything is shut down in reverse order.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node as RosNode

from services.common.bus import BusSettings, Node


@contextmanager
def bus_and_ros(service: str, settings: BusSettings, node_name: str, namespace: str,
                threads: int = 4) -> Iterator[tuple[Node, RosNode]]:
    rclpy.init()
    try:
        with Node(service, settings) as bus:
            ros = rclpy.create_node(node_name, namespace=namespace)
            ex = MultiThreadedExecutor(num_threads=threads)
            ex.add_node(ros)
            threading.Thread(target=ex.spin, daemon=True, name="rclpy").start()
            try:
                yield bus, ros
            finally:
                ex.shutdown(timeout_sec=2.0)
                ros.destroy_node()
    except ExternalShutdownException:
        pass
    finally:
        if rclpy.ok():
            rclpy.shutdown()
