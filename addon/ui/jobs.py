"""Cancellable jobs for operators: the pure part of a job runs in a worker thread, Esc stops it.

An operator using :class:`JobOperator` builds a job in ``execute`` (main thread: it reads the
scene) and hands it to :meth:`JobOperator.start`.  The job's ``run(progress, should_stop)`` does
the long pure work (no bpy) and returns ``None`` when stopped; :meth:`JobOperator.done` is then
called in the main thread with the result to write it on the scene.  A stopped job writes
nothing, so the scene stays as it was.  In background mode (no event loop) the same job runs
synchronously in ``execute``.  Track, Recognise and Segment all run this way; an operator whose
job reports progress or stops differently overrides :meth:`~JobOperator.progress_fraction`,
:meth:`~JobOperator.stopped_message` and :meth:`~JobOperator.finish_job`.
"""

import threading
import traceback

import bpy

from ..body.errors import InputError


class JobOperator:
    """Mixin of operators running a job (see the module): worker thread, progress, Esc."""

    job_name = "the run"

    def start(self, context, job):
        self._job = job
        self._state = {"fraction": 0.0, "result": None, "error": None, "stop": False}
        if bpy.app.background:
            self._work()
            return self._finish(context)
        self._thread = threading.Thread(target=self._work, daemon=True)
        self._thread.start()
        wm = context.window_manager
        wm.progress_begin(0, 100)
        self._timer = wm.event_timer_add(0.25, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def progress_fraction(self, fraction, *_):
        """The share done (0–1) from the job's progress call (default: its first argument)."""
        return fraction

    def stopped_message(self, result):
        """The warning for a stopped run, or None when ``result`` is a finished one."""
        return f"stopped {self.job_name}; the scene is unchanged" if result is None else None

    def finish_job(self, context, result):
        """Write a finished ``result`` on the scene (main thread); returns what :meth:`done` gets."""
        return self._job.finish(result)

    def _work(self):
        state = self._state
        try:
            state["result"] = self._job.run(
                progress=lambda *args: state.update(fraction=self.progress_fraction(*args)),
                should_stop=lambda: state["stop"])
        except (InputError, OSError) as error:
            state["error"] = error
        except Exception as error:  # a bug: reported as an error, never as a stop; the traceback to the console
            traceback.print_exc()
            state["error"] = error

    def modal(self, context, event):
        if event.type == "ESC":
            self._state["stop"] = True
        if event.type != "TIMER":
            return {"RUNNING_MODAL"}
        context.window_manager.progress_update(int(100 * self._state["fraction"]))
        if self._thread.is_alive():
            return {"RUNNING_MODAL"}
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        return self._finish(context)

    def _finish(self, context):
        state = self._state
        if state["error"] is not None:
            self.report({"ERROR"}, str(state["error"]))
            return {"CANCELLED"}
        stopped = self.stopped_message(state["result"])
        if stopped is not None:
            self.report({"WARNING"}, stopped)
            return {"CANCELLED"}
        try:
            return self.done(context, self.finish_job(context, state["result"]))
        except (InputError, OSError) as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
