"""`RecorderProcess`: the recorder in a process of its own, the way the appliance records.

Why (measured in the demo, DESIGN.md "Recording"): ~1,500 messages a second encoded and written in the
capture process take the interpreter lock from the pods' reader threads and the tick loop. Here the
capture process only encodes each message (orjson, a few microseconds) and appends it to a batch; a sender
thread hands the batch to the child every `batch_interval_s` over a pipe; the child runs an ordinary
`Recorder` (small chunks, scheduled fdatasync, rotation, disk-full handling) and reports its status back.

Never blocks the caller: a child that is slow or stuck makes the pending batch grow up to
`settings.queue_messages`, after which messages are dropped and counted. A child that dies (killed, out of
memory) leaves a file `sipose recover` salvages; the status says so and later writes are counted drops.
When the capture process dies, the child reads end-of-file on its pipe and finishes the file cleanly.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from edge.priority import TICK_PRIORITY
from edge.recording.writer import (
    STATE_CLOSED,
    STATE_ERROR,
    STATE_RECORDING,
    Recorder,
    RecorderSettings,
    RecorderStatus,
    RecordingSink,
    encode_message,
)

STATUS_INTERVAL_S = 0.25  # how often the child reports its status while recording
_Batch = list[tuple[str, bytes, int]]


def _child_main(folder: str, settings: RecorderSettings, inbox: Connection, outbox: Connection) -> None:
    """The child: write every batch received until the sentinel (None) or end-of-file, then finish."""
    recorder = Recorder(folder, settings)
    outbox.send(recorder.status())  # the file it opened, at once
    t_status_s = time.monotonic()
    try:
        while True:
            try:
                ready = inbox.poll(STATUS_INTERVAL_S)
                batch: _Batch | None = inbox.recv() if ready else []
            except (EOFError, OSError):  # the capture process is gone: finish the file
                break
            if batch is None:
                break
            for topic, data, t_ns in batch:
                recorder.write_encoded(topic, data, t_ns)
            now_s = time.monotonic()
            if now_s - t_status_s >= STATUS_INTERVAL_S:
                t_status_s = now_s
                outbox.send(recorder.status())
    finally:
        status = recorder.close()
        try:
            outbox.send(status)
        except OSError:
            pass


class RecorderProcess(RecordingSink):
    """A Recorder running in a child process (see the module docstring); the same write interface."""

    def __init__(
        self,
        folder: str | os.PathLike[str],
        settings: RecorderSettings | None = None,
        batch_interval_s: float = 0.05,
    ) -> None:
        self.folder = Path(folder)
        self.settings = settings or RecorderSettings()
        self.batch_interval_s = batch_interval_s
        # A program of its own (python -m edge.recording.process), batches over its stdin, status on its
        # stdout: nothing is forked from a process that runs reader threads.
        self.process = subprocess.Popen(
            [sys.executable, "-m", "edge.recording.process", str(self.folder),
             json.dumps(dataclasses.asdict(self.settings))],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, close_fds=True,
        )  # fmt: skip
        assert self.process.stdin is not None and self.process.stdout is not None
        self._inbox = Connection(os.dup(self.process.stdin.fileno()), readable=False)
        self._outbox = Connection(os.dup(self.process.stdout.fileno()), writable=False)
        self.process.stdin.close()
        self.process.stdout.close()
        self._init_sink()
        self._lock = threading.Lock()
        # The sender thread and status() both read the child's reports; a Connection read by two threads at
        # once interleaves their bytes (a corrupt pickle: seen once in the service test), so one at a time.
        self._reports_lock = threading.Lock()
        self._batch: _Batch = []
        self._pending = 0  # messages handed to the sender thread, not yet sent
        self._dropped = 0  # dropped on this side (full, not encodable, child gone)
        self._last_error = ""
        self._child_status: RecorderStatus | None = None
        self._closed = False
        self._wake = threading.Event()
        self._sender = threading.Thread(target=self._send_loop, name="recorder-sender", daemon=True)
        self._sender.start()

    @property
    def pid(self) -> int | None:
        return self.process.pid

    # --- RecordingSink --------------------------------------------------------------------------------

    def _submit(self, topic: str, payload: Callable[[], Any]) -> None:
        t_ns = time.time_ns()
        try:
            data = encode_message(topic, payload())
        except (TypeError, ValueError, AttributeError) as exc:
            self._drop(f"{topic}: message not encodable ({exc})")
            return
        with self._lock:
            if self._closed or len(self._batch) + self._pending >= self.settings.queue_messages:
                self._dropped += 1
                self._last_error = self._last_error or f"{topic}: recorder queue full or closed"
                return
            self._batch.append((topic, data, t_ns))

    def _drop(self, why: str) -> None:
        with self._lock:
            self._dropped += 1
            self._last_error = why

    # --- status and close -----------------------------------------------------------------------------

    def status(self) -> RecorderStatus:
        """The child's latest report, with this side's drops added; a dead child reads as stopped."""
        self._read_reports()
        with self._lock:
            dropped, error = self._dropped + self.bad_samples, self._last_error or self.sink_error
        child = self._child_status
        if child is None:
            child = RecorderStatus(STATE_RECORDING, None, (), 0, 0, 0, "", 0, 0.0, 0.0)
        state, last_error = child.state, child.last_error or error
        if state == STATE_RECORDING and not self._alive():
            state = STATE_ERROR
            last_error = f"the recorder process exited (code {self.process.returncode}); recording stopped"
        return dataclasses.replace(
            child, state=state, last_error=last_error, dropped_messages=child.dropped_messages + dropped
        )

    def flush(self, timeout_s: float = 5.0) -> None:
        """Hand everything batched so far to the child (it writes it soon after)."""
        self.flush_pod_batches()
        self._wake.set()
        deadline_s = time.monotonic() + timeout_s
        while time.monotonic() < deadline_s:
            with self._lock:
                if not self._batch and not self._pending:
                    return
            time.sleep(0.005)

    def close(self, timeout_s: float = 10.0) -> RecorderStatus:
        """Send what is left, let the child finish its file, and return its final status."""
        self.flush_pod_batches()
        with self._lock:
            already, self._closed = self._closed, True
        if not already:
            self._wake.set()
            self._sender.join(timeout=timeout_s)
            try:
                self.process.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        status = self.status()
        if status.state == STATE_RECORDING:
            status = dataclasses.replace(status, state=STATE_CLOSED)
        return status

    def __enter__(self) -> RecorderProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- internals ------------------------------------------------------------------------------------

    def _alive(self) -> bool:
        return self.process.poll() is None

    def _read_reports(self) -> None:
        with self._reports_lock:
            try:
                while self._outbox.poll():
                    self._child_status = self._outbox.recv()
            except (EOFError, OSError):
                pass

    def _send_loop(self) -> None:
        while True:
            self._wake.wait(self.batch_interval_s)
            self._wake.clear()
            TICK_PRIORITY.wait()  # not while a tick runs (edge.priority)
            with self._lock:
                batch, self._batch = self._batch, []
                self._pending = len(batch)
                closing = self._closed
            try:
                if batch:
                    self._inbox.send(batch)  # may block while the child catches up: only this thread
                if closing:
                    self._inbox.send(None)
                    self._inbox.close()
            except (BrokenPipeError, OSError):
                with self._lock:
                    self._dropped += len(batch)
                    self._last_error = "the recorder process is gone; recording stopped"
                    self._closed = True
                closing = True
            with self._lock:
                self._pending = 0
            self._read_reports()
            if closing:
                return


def main(argv: list[str] | None = None) -> int:
    """The child's entry point: `python -m edge.recording.process FOLDER SETTINGS_JSON`."""
    folder, settings_json = (sys.argv[1:] if argv is None else argv)[:2]
    settings = RecorderSettings(**json.loads(settings_json))
    inbox, outbox = Connection(os.dup(0), writable=False), Connection(os.dup(1), readable=False)
    # Nothing else may write to the status pipe.
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    _child_main(folder, settings, inbox, outbox)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
