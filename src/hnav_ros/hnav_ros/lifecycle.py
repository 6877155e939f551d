"""Managed (lifecycle) nodes as in Nav2: configure / activate / deactivate / cleanup, with autostart.

Each harmonic_nav node is a :class:`rclpy.lifecycle.LifecycleNode` (it offers ``~/change_state``,
``~/get_state``, ... like any managed ROS 2 node). With ``autostart`` true (the default, for a node
started on its own) it configures and activates itself when built; the runner sets it false and
drives the transitions itself (:meth:`harmonic_nav.runner.Graph.bring_up`), in order, as Nav2's
lifecycle manager does. A configuration error found while configuring is raised from the
constructor in autostart mode (one line, as before) and fails the transition otherwise.
"""
from __future__ import annotations

from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn

from .params import AUTOSTART  # noqa: F401  (re-exported)


class ManagedNode(LifecycleNode):
    """Subclasses implement ``configure``/``activate``/``deactivate``/``cleanup`` (plain methods, may raise)."""

    def __init__(self, name: str, **kwargs):
        super().__init__(name, **kwargs)
        self.lc_active = False
        self.lc_error: Exception | None = None

    def destroy_node(self) -> None:
        """``Node.destroy_node`` and then the lifecycle state machine, which rclpy's LifecycleNode leaves to
        the garbage collector: it holds the node's handle (and its ~/transition_event publisher), so the
        node stayed on the domain for as long as anything referred to it."""
        super().destroy_node()
        machine = getattr(self, '_state_machine', None)
        if machine is not None:
            machine.destroy_when_not_in_use()

    def autostart(self, enabled: bool) -> None:
        """Call at the end of ``__init__``: configure and activate now if ``enabled``."""
        if not enabled:
            return
        for trigger in (self.trigger_configure, self.trigger_activate):
            if trigger() != TransitionCallbackReturn.SUCCESS:
                err = self.lc_error or RuntimeError(f'{self.get_name()}: {trigger.__name__} failed')
                raise err

    def _run(self, what, fn) -> TransitionCallbackReturn:
        self.lc_error = None
        try:
            fn()
        except Exception as exc:                   # reported to the caller of the transition
            self.lc_error = exc
            self.get_logger().error(f'{what} failed: {exc}')
            return TransitionCallbackReturn.FAILURE
        return TransitionCallbackReturn.SUCCESS

    def on_configure(self, state) -> TransitionCallbackReturn:
        return self._run('configure', self.configure)

    def on_activate(self, state) -> TransitionCallbackReturn:
        ret = self._run('activate', self.activate)
        if ret == TransitionCallbackReturn.SUCCESS:
            self.lc_active = True
            super().on_activate(state)
        return ret

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        self.lc_active = False
        ret = self._run('deactivate', self.deactivate)
        super().on_deactivate(state)
        return ret

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        return self._run('cleanup', self.cleanup)

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        if self.lc_active:
            self.lc_active = False
            self._run('deactivate', self.deactivate)
        return TransitionCallbackReturn.SUCCESS

    # -- the node's own work --------------------------------------------------------------------
    def configure(self) -> None:
        pass

    def activate(self) -> None:
        pass

    def deactivate(self) -> None:
        pass

    def cleanup(self) -> None:
        pass
