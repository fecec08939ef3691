"""A plain rclpy participant for the tests: publishes with rclpy's default QoS and subscribes with its default
reliability and durability, keeping the last SUBSCRIPTION_DEPTH messages.

Fast DDS acknowledges a sample once it is in the reader's history; the test's Python takes it from there when it
spins. A history of rclpy's default 10 lost messages whenever a loaded machine kept the test from spinning for ten
of the sender's messages (a quarter of a second of lockstep); this one holds a whole test's worth."""
import time

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor

SUBSCRIPTION_DEPTH = 1000


class RclpyPeer:
    def __init__(self, domain_id, name="test_peer"):
        self.context = Context()
        rclpy.init(context=self.context, domain_id=int(domain_id))
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.received = {}
        self.publishers = []
        self.subscriptions = []

    def subscribe(self, msg_type, topic):
        self.received[topic] = []
        sub = self.node.create_subscription(msg_type, topic, self.received[topic].append, SUBSCRIPTION_DEPTH)
        self.subscriptions.append(sub)
        return self.received[topic]

    def publisher(self, msg_type, topic):
        pub = self.node.create_publisher(msg_type, topic, 10)
        self.publishers.append(pub)
        return pub

    def spin_for(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))

    def spin_until(self, predicate, timeout):
        end = time.monotonic() + timeout
        while time.monotonic() < end and not predicate():
            self.executor.spin_once(timeout_sec=0.05)
        return predicate()

    def matched(self):
        """Whether this side has matched every publisher and subscription with a remote one. The remote side may
        not have matched us yet: what it sent so far may be lost, and what we send may be. Wait for a message
        from it (a node's diagnostics come once a second) or for its answer to ours, not for a fixed time."""
        return (all(p.get_subscription_count() > 0 for p in self.publishers)
                and all(s.get_publisher_count() > 0 for s in self.subscriptions))

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)
