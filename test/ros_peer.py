"""The one way tests run a node of their own: its own rclpy context (so several can live in one
process next to each other), spun by a background thread until `close()`."""
from __future__ import annotations

import threading


class SpinningNode:
    """A node `self.node` in a private context. Subclasses create their publishers and
    subscriptions in __init__ after calling this one, then call `self.start()`."""

    def __init__(self, name: str, namespace: str | None = None):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        kw = {"namespace": namespace} if namespace else {}
        self.node = rclpy.create_node(name, context=self.context, **kw)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._running = False
        self._thread = threading.Thread(target=self._spin, daemon=True)

    def start(self):
        self._running = True
        self._thread.start()
        return self

    def _spin(self):
        while self._running and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def close(self):
        self._running = False
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
