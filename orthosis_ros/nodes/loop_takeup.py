"""The control loop node's take-up of a published design (:class:`LoopDesignTakeUp`, a part of
:class:`orthosis_ros.nodes.control_loop.ControlLoopNode`): built in a worker process
(:mod:`orthosis_ros.ros.takeup`), swapped into the controller and the drive together between
two ticks, under the loop's lock; what the swap replaced is freed, and the node's line logged,
on the take-up thread.
"""

from __future__ import annotations

import time

import yaml
from std_msgs.msg import String

from ..core import fourbar as fb
from ..ros.topics import DESIGN_TOPIC

__all__ = ["LoopDesignTakeUp"]


class LoopDesignTakeUp:
    """Design take-up methods of the control loop node (a mixin over its ``loop``, ``lock``,
    ``mechanism`` and ``takeup``)."""

    def _swap_design(self) -> None:
        """Called by the publish timer; timed by ``takeup.step`` into ``takeup.cost`` (one
        attribute read unless a build is ready)."""
        if self.takeup is not None and self.loop is not None:
            self.takeup.step(self._apply_design)

    def _apply_design(self, done) -> float:
        """Both the controller's and the driver's transmission at once, under the loop's
        lock; a refusal logged. Returns how long it held the lock [s]: the only part of the
        step the loop thread can wait on."""
        log = self.get_logger()
        if done.error is not None:
            self.takeup.defer(lambda: log.error(f"{done.label} refused: {done.error}"))
            return 0.0
        prepared, table, design = done.built
        with self.lock:
            t0 = time.perf_counter()
            old = self.loop.controller.apply_mechanism(prepared)
            old_table, self.loop.drive.table, self.mechanism = self.loop.drive.table, table, \
                design
            held = time.perf_counter() - t0
        self.takeup.defer(lambda: log.info(f"took up mechanism from {done.label} "
                                           f"({done.timing()})"), old, old_table)
        return held

    def _on_design_yaml(self, msg: String) -> None:
        if self.loop is None:
            return
        try:
            self.takeup.submit(fb.from_mapping(yaml.safe_load(msg.data)), DESIGN_TOPIC)
        except (ValueError, yaml.YAMLError) as exc:
            self.get_logger().error(f"{DESIGN_TOPIC} refused: {exc}")

    def _stop_takeup(self) -> None:
        """Stop the worker and log what the take-up cost the loop's ticks (if a design came)."""
        if self.takeup is not None:
            self.takeup.shutdown()
            if self.takeup.cost.steps:
                self.get_logger().info(self.takeup.cost.line())
            self.takeup = None
