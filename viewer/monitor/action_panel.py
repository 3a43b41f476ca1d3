"""The "Actions" folder: a button per action, the progress bar and status line, the send
confirmation, and the worker thread that runs one action at a time."""

from __future__ import annotations

import sys
import threading
from collections.abc import Callable

from twin.errors import TwinError
from viewer.monitor.actions import ACTION_LABELS

HINTS = {"match": "Identify J, B, R, L of the twin from the recent data",
         "tune": "Optimize the controller gains on the matched twin (ITAE)",
         "send": "Send the tuned gains to the physical controller"}  # fmt: skip


class ActionPanel:
    """The buttons of the monitor's actions, refused on the server when ``refusal`` says so.

    Args:
        server: The ``viser.ViserServer``.
        actions: {"match": fn, "tune": fn, "send": fn}, each ``fn(progress) -> str``.
        refusal: ``refusal(name)``: why an action may not run (None: it may).
        on_done: Called (in the worker thread) after each action, whatever its outcome.
    """

    def __init__(self, server, actions: dict[str, Callable], refusal: Callable[[str], str | None],
                 on_done: Callable[[], None]) -> None:
        self.server = server
        self.actions = actions
        self.refusal = refusal
        self.on_done = on_done
        self.job: threading.Thread | None = None
        gui = server.gui
        buttons = {}
        with gui.add_folder("Actions", order=7):
            for name, label in ACTION_LABELS.items():
                why = refusal(name)
                buttons[name] = gui.add_button(label, disabled=why is not None, hint=f"Disabled: {why}" if why else HINTS[name],
                                               **({"color": "red"} if name == "send" else {}))  # fmt: skip
            self.progress = gui.add_progress_bar(0.0, visible=False, animated=True)
            self.status_md = gui.add_markdown("_Idle._")
        self.match_button, self.tune_button, self.send_button = buttons["match"], buttons["tune"], buttons["send"]
        self.match_button.on_click(lambda _: self.start_job("match"))
        self.tune_button.on_click(lambda _: self.start_job("tune"))
        self.send_button.on_click(lambda event: self.confirm_send(event))

    def refuse(self, name: str) -> bool:
        """Show (page and stderr) why ``name`` may not run; True when refused."""
        why = self.refusal(name)
        if why is not None:
            self.status_md.content = f"**Refused:** {why}."
            print(f"servotwin monitor: refused a click on {ACTION_LABELS[name]!r}: {why}", file=sys.stderr, flush=True)
        return why is not None

    def confirm_send(self, event) -> None:
        """Ask the person who clicked (a modal in their browser) before sending gains."""
        if self.refuse("send"):
            return
        target = event.client.gui if event.client is not None else self.server.gui
        with target.add_modal("Send gains to the physical controller?") as modal:
            target.add_markdown("The new gains take effect on the real drive at once. The twin loop verifies "
                                "the response afterwards and rolls back if it got worse.")  # fmt: skip
            confirm = target.add_button("Send", color="red")
            cancel = target.add_button("Cancel")

        @confirm.on_click
        def _(_) -> None:
            modal.close()
            self.start_job("send")

        @cancel.on_click
        def _(_) -> None:
            modal.close()
            self.status_md.content = "_Send cancelled._"

    def start_job(self, name: str) -> None:
        """Run an action in a worker thread (one at a time), showing progress; refused
        (nothing runs) when ``refusal`` says so."""
        if self.refuse(name):
            return
        if self.job is not None and self.job.is_alive():
            self.status_md.content = f"_Busy: wait for the running job to finish before starting {name}._"
            return
        action = self.actions[name]
        buttons = (self.match_button, self.tune_button, self.send_button)
        enabled = [not b.disabled for b in buttons]
        for b in buttons:
            b.disabled = True
        self.progress.value, self.progress.visible = 0.0, True
        self.status_md.content = f"**{name}**: running…"

        def progress(fraction: float, text: str = "") -> None:
            self.progress.value = float(min(max(fraction, 0.0), 1.0) * 100.0)
            if text:
                self.status_md.content = f"**{name}**: {text}"

        def work() -> None:
            try:
                result = action(progress)
                self.status_md.content = f"**{name}** done. {result or ''}"
            except TwinError as exc:
                self.status_md.content = f"**{name}** failed: {exc}"
            except Exception as exc:  # a bug: show it, keep the monitor alive
                self.status_md.content = f"**{name}** crashed: {type(exc).__name__}: {exc}"
            finally:
                self.progress.visible = False
                for b, was_enabled in zip(buttons, enabled):
                    b.disabled = not was_enabled
                self.on_done()

        self.job = threading.Thread(target=work, name=f"monitor-{name}", daemon=True)
        self.job.start()
