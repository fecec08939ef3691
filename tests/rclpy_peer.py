"""A plain rclpy participant for the tests: publishes and subscribes with rclpy's default QoS."""
import time

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor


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
        sub = self.node.create_subscription(msg_type, topic, self.received[topic].append, 10)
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
        return (all(p.get_subscription_count() > 0 for p in self.publishers)
                and all(s.get_publisher_count() > 0 for s in self.subscriptions))

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)
