"""Training queue dock: jobs and sweeps, their progress, ETA and live log; start/pause/cancel/retry.

Architecture: a thin Qt view over ``core.jobs.queue.JobQueue`` (the model, which persists
itself) and a runner (``core.jobs.local_runner.LocalRunner``, which owns the worker processes,
or ``core.jobs.runners.Runners``: local and Ray jobs in one queue; the Runner column says
which runs each job). The panel subscribes to the queue's change events and redraws; every
button goes through a queue or runner method. A timer calls ``runner.poll()`` (reap finished or
dead workers, start queued jobs) and refreshes progress and the selected job's log from its
run folder. Training never runs in this process, and neither does Ray: with ``Runners``, the
Ray row sets the cluster address (``ray_address_changed`` tells whoever keeps settings), and
connecting happens in a helper process, so the panel only ever shows how it goes. The "nice" box
sets how much lower than the studio the local runner starts its next workers
(``worker_nice_changed`` tells whoever keeps settings; running workers keep their priority).
"""
from __future__ import annotations

import shiboken6
from PySide6.QtCore import QAbstractTableModel, QModelIndex, Qt, QTimer, Signal
from PySide6.QtGui import QFont
from PySide6.QtWidgets import (QAbstractItemView, QCheckBox, QHBoxLayout, QHeaderView, QLabel, QLineEdit,
                               QPlainTextEdit, QPushButton, QSpinBox, QSplitter, QTableView, QVBoxLayout, QWidget,
                               QDialog)

from core.errors import SMPError
from core.jobs.local_runner import LocalRunner
from core.jobs.queue import ACTIVE, DONE, Job, JobQueue, JobSpec

POLL_MS = 500
NO_JOB_HINT = "Select a job to follow its log"
COLUMNS = ("Job", "Status", "Progress", "ETA", "Message", "Runner")
MESSAGE_COLUMN, RUNNER_COLUMN = 4, 5


def format_eta(seconds: float | None) -> str:
    if seconds is None:
        return ""
    s = int(round(seconds))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s // 3600}h{(s % 3600) // 60:02d}m"


class JobTableModel(QAbstractTableModel):
    def __init__(self, queue: JobQueue, runner: LocalRunner, parent=None):
        super().__init__(parent)
        self.queue = queue
        self.runner = runner

    def rowCount(self, parent=QModelIndex()) -> int:
        return 0 if parent.isValid() else len(self.queue.jobs)

    def columnCount(self, parent=QModelIndex()) -> int:
        return len(COLUMNS)

    def headerData(self, section, orientation, role=Qt.ItemDataRole.DisplayRole):
        if role == Qt.ItemDataRole.DisplayRole and orientation == Qt.Orientation.Horizontal:
            return COLUMNS[section]
        return None

    def job(self, row: int) -> Job | None:
        return self.queue.jobs[row] if 0 <= row < len(self.queue.jobs) else None

    def data(self, index, role=Qt.ItemDataRole.DisplayRole):
        job = self.job(index.row())
        if job is None:
            return None
        col = index.column()
        if role == Qt.ItemDataRole.DisplayRole:
            if col == 0:
                return job.name + (f"  [sweep {job.sweep}]" if job.sweep else "")
            if col == 1:
                return job.status
            if col in (2, 3):
                p = self.runner.progress(job)
                if col == 2:
                    return f"{p.iteration}/{p.total} ({100 * p.fraction:.0f}%)" if job.run_dir else f"0/{p.total}"
                return format_eta(p.eta_seconds)
            if col == MESSAGE_COLUMN:
                return job.message.splitlines()[0] if job.message else ""
            if col == RUNNER_COLUMN:
                return job.runner
        if role == Qt.ItemDataRole.ToolTipRole:
            if col == RUNNER_COLUMN:
                return job.runner + (f" ({job.runner_id})" if job.runner_id else "")
            return (job.message or job.run_dir or job.name)
        if role == Qt.ItemDataRole.ForegroundRole and col == 1:
            from PySide6.QtGui import QColor
            return QColor({"failed": "#c0392b", "finished": "#1e8449", "running": "#1f618d",
                           "paused": "#b9770e"}.get(job.status, "#555"))
        return None

    def refresh(self) -> None:
        self.beginResetModel()
        self.endResetModel()


class QueuePanel(QWidget):
    run_opened = Signal(str)  # a job's run folder, double-clicked
    error = Signal(str)
    ray_address_changed = Signal(str)  # a Ray address the runner took ("" for none), to be remembered
    worker_nice_changed = Signal(int)  # how much lower new local workers run, to be remembered

    def __init__(self, queue: JobQueue, runner: LocalRunner, parent=None, poll_ms: int = POLL_MS):
        super().__init__(parent)
        self.queue = queue
        self.runner = runner
        self.model = JobTableModel(queue, runner, self)
        self.table = QTableView()
        self.table.setModel(self.model)
        self.table.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        self.table.setSelectionMode(QAbstractItemView.SelectionMode.SingleSelection)
        self.table.horizontalHeader().setSectionResizeMode(0, QHeaderView.ResizeMode.ResizeToContents)
        self.table.horizontalHeader().setSectionResizeMode(MESSAGE_COLUMN, QHeaderView.ResizeMode.Stretch)
        self.table.horizontalHeader().setSectionResizeMode(RUNNER_COLUMN, QHeaderView.ResizeMode.ResizeToContents)
        self.table.verticalHeader().setVisible(False)
        self.log = QPlainTextEdit()
        self.log.setReadOnly(True)
        self.log.setFont(QFont("monospace", 8))
        self.log.setPlaceholderText(NO_JOB_HINT)

        self.add_button = QPushButton("Add job…")
        self.run_box = QCheckBox("Run queue")
        self.run_box.setChecked(queue.running_allowed)
        self.run_box.setToolTip("Start queued jobs as slots free up")
        self.concurrency = QSpinBox()
        self.concurrency.setRange(1, 64)
        self.concurrency.setValue(queue.max_concurrent)
        self.concurrency.setPrefix("max ")
        self.concurrency.setSuffix(" at once")
        self._local = runner.by_kind.get(LocalRunner.RUNNER) if hasattr(runner, "by_kind") else runner
        self.worker_nice = QSpinBox()
        self.worker_nice.setRange(0, 19)  # the most a nice value can be lowered
        self.worker_nice.setPrefix("workers nice +")
        self.worker_nice.setSpecialValueText("workers not niced")
        self.worker_nice.setToolTip("How much lower than the studio new training workers run (nice; 0: the same "
                                    "priority). Lower, the viewer stays smooth on a machine with few cores while "
                                    "they train; workers already running keep theirs.")
        self.worker_nice.setValue(int(getattr(self._local, "nice", 0)))
        self.worker_nice.setVisible(hasattr(self._local, "nice"))  # no local runner: nothing to set
        self.pause_button = QPushButton("Pause")
        self.cancel_button = QPushButton("Cancel")
        self.retry_button = QPushButton("Retry")
        self.remove_button = QPushButton("Remove")
        self.up_button = QPushButton("▲")
        self.down_button = QPushButton("▼")
        bar = QHBoxLayout()
        for w in (self.add_button, self.run_box, self.concurrency, self.worker_nice, self.pause_button,
                  self.cancel_button, self.retry_button, self.remove_button, self.up_button, self.down_button):
            bar.addWidget(w)
        bar.addStretch(1)
        self.summary = QLabel()
        bar.addWidget(self.summary)

        self.ray_address = QLineEdit(getattr(getattr(runner, "ray", None), "address", ""))
        self.ray_address.setPlaceholderText("Ray cluster: host:port or ray://host:10001 (empty: this machine only)")
        self.ray_connect = QPushButton("Connect")
        self.ray_connect.setToolTip("Send the queue's \"ray\" jobs to this cluster (connects in the background)")
        self.ray_state = QLabel()
        ray_row = QHBoxLayout()
        ray_row.addWidget(QLabel("Ray:"))
        ray_row.addWidget(self.ray_address, 2)
        ray_row.addWidget(self.ray_connect)
        ray_row.addWidget(self.ray_state, 3)
        self.ray_bar = QWidget()
        self.ray_bar.setLayout(ray_row)
        ray_row.setContentsMargins(0, 0, 0, 0)
        self._ray_choice = hasattr(runner, "set_ray")  # a bare LocalRunner has no cluster to choose
        self.ray_bar.setVisible(self._ray_choice)

        split = QSplitter()
        split.addWidget(self.table)
        split.addWidget(self.log)
        split.setStretchFactor(0, 3)
        split.setStretchFactor(1, 2)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(2, 2, 2, 2)
        lay.addLayout(bar)
        lay.addWidget(self.ray_bar)
        lay.addWidget(split, 1)

        self.add_button.clicked.connect(lambda: self.open_dialog())  # not clicked(checked) as the base
        self.run_box.toggled.connect(self.queue.set_running_allowed)
        self.concurrency.valueChanged.connect(self.queue.set_max_concurrent)
        self.worker_nice.valueChanged.connect(self.set_worker_nice)
        self.pause_button.clicked.connect(self.toggle_pause_selected)
        self.ray_connect.clicked.connect(self.apply_ray_address)
        self.ray_address.returnPressed.connect(self.apply_ray_address)
        self.cancel_button.clicked.connect(lambda: self._act(self.runner.cancel))
        self.retry_button.clicked.connect(lambda: self._act(self.queue.retry))
        self.remove_button.clicked.connect(lambda: self._act(self.queue.remove))
        self.up_button.clicked.connect(lambda: self._act(lambda i: self.queue.move(i, -1)))
        self.down_button.clicked.connect(lambda: self._act(lambda i: self.queue.move(i, 1)))
        self.table.selectionModel().selectionChanged.connect(lambda *_: self._update_controls())
        self.table.doubleClicked.connect(self._on_double_click)
        self._selected_id: str | None = None
        self.queue.subscribe(self._on_queue_changed)
        self.timer = QTimer(self)
        self.timer.setInterval(poll_ms)
        self.timer.timeout.connect(self.tick)
        self.timer.start()
        self._on_queue_changed(None)

    # --- model events -------------------------------------------------------------------
    def _on_queue_changed(self, _job_id) -> None:
        if not shiboken6.isValid(self):  # deleted without shutdown(): stop listening
            self.queue.unsubscribe(self._on_queue_changed)
            return
        sel = self.selected_job()
        keep = sel.id if sel is not None else self._selected_id
        self.model.refresh()
        # the queue-wide settings as the file has them (another process may have changed them)
        for box, value, now, setter in ((self.run_box, self.queue.running_allowed, self.run_box.isChecked(),
                                         self.run_box.setChecked),
                                        (self.concurrency, self.queue.max_concurrent, self.concurrency.value(),
                                         self.concurrency.setValue)):
            if value != now:  # only a change from elsewhere: never under a value being typed
                box.blockSignals(True)
                setter(value)
                box.blockSignals(False)
        if keep is not None:
            for row, j in enumerate(self.queue.jobs):
                if j.id == keep:
                    self.table.selectRow(row)
                    break
        self._update_controls()

    def shutdown(self) -> None:
        """Stop polling and leave the queue (workers keep running; the next session adopts them)."""
        self.timer.stop()
        self.queue.unsubscribe(self._on_queue_changed)

    # --- polling ------------------------------------------------------------------------
    def tick(self) -> None:
        try:
            self.runner.poll()
        except SMPError as exc:  # e.g. a run folder that cannot be written
            self.error.emit(str(exc))
        if self.queue.with_status(*ACTIVE):
            self.model.dataChanged.emit(self.model.index(0, 2), self.model.index(len(self.queue.jobs) - 1, 3))
        self._update_log()
        counts = {s: len(self.queue.with_status(s)) for s in ("running", "queued", "failed")}
        text = f"{counts['running']} running, {counts['queued']} queued, {counts['failed']} failed"
        elsewhere = self.queue.runs_elsewhere()  # `queue run` in a shell: it starts the jobs, this window shows them
        self.summary.setText(text + (" · started by another process" if elsewhere else ""))
        self.summary.setToolTip(f"{elsewhere} starts and watches these jobs; jobs added here start there, and "
                                f"this window takes over when it ends" if elsewhere else "")
        self._update_ray_state()

    # --- workers' priority and the Ray cluster -------------------------------------------
    def set_worker_nice(self, value: int) -> None:
        """Start local workers from now on ``value`` lower than the studio (0: the same priority)."""
        if not hasattr(self._local, "nice"):
            return
        self._local.nice = int(value)
        self.worker_nice_changed.emit(int(value))

    def apply_ray_address(self) -> None:
        """Send "ray" jobs to the typed address (empty: none); connecting goes on in the background."""
        text = self.ray_address.text().strip()
        try:
            self.runner.set_ray(text)
        except SMPError as exc:  # a malformed address: nothing changes
            self.error.emit(str(exc))
            return
        self.ray_address_changed.emit(text)
        self._update_ray_state()

    def _update_ray_state(self) -> None:
        if not self._ray_choice:
            return
        ray = getattr(self.runner, "ray", None)
        if ray is not None:
            text = ray.state()
        else:
            waiting = sum(j.runner == "ray" for j in self.queue.with_status("queued"))
            text = f"{waiting} Ray job(s) wait for a cluster address" if waiting else "this machine only"
        if text != self.ray_state.text():
            self.ray_state.setText(text)
            self.ray_state.setToolTip(text)

    def _update_log(self) -> None:
        job = self.selected_job()
        text = self.runner.log_text(job) if job is not None else ""
        if job is not None and job.message and job.status == "failed":
            text = (text + "\n\n" if text else "") + "FAILED: " + job.message
        hint = (NO_JOB_HINT if job is None else
                f"{job.spec.label()}: {job.status}, nothing logged yet" if job.status in ("running", "queued", "paused")
                else f"{job.spec.label()}: {job.status}, no log")
        if hint != self.log.placeholderText():
            self.log.setPlaceholderText(hint)  # an empty log of a selected job says so, not "select a job"
        if text != self.log.toPlainText():
            self.log.setPlainText(text)
            self.log.verticalScrollBar().setValue(self.log.verticalScrollBar().maximum())

    # --- selection and actions ----------------------------------------------------------
    def selected_job(self) -> Job | None:
        rows = self.table.selectionModel().selectedRows() if self.table.selectionModel() else []
        return self.model.job(rows[0].row()) if rows else None

    def select(self, job_id: str) -> None:
        for row, j in enumerate(self.queue.jobs):
            if j.id == job_id:
                self.table.selectRow(row)
                self._selected_id = job_id
        self._update_controls()

    def _act(self, fn) -> None:
        job = self.selected_job()
        if job is None:
            return
        try:
            fn(job.id)
        except SMPError as exc:
            self.error.emit(str(exc))

    def toggle_pause_selected(self) -> None:
        job = self.selected_job()
        if job is None:
            return
        if job.status == "paused":
            self._act(self.runner.resume)
        elif job.status == "running":
            self._act(self.runner.pause)

    def _update_controls(self) -> None:
        job = self.selected_job()
        self._selected_id = job.id if job is not None else self._selected_id
        status = job.status if job is not None else None
        self.pause_button.setText("Resume" if status == "paused" else "Pause")
        self.pause_button.setEnabled(status in ACTIVE)
        self.cancel_button.setEnabled(status in ("queued", "running", "paused"))
        self.retry_button.setEnabled(status in DONE)
        self.remove_button.setEnabled(status is not None and status not in ACTIVE)
        self.up_button.setEnabled(job is not None)
        self.down_button.setEnabled(job is not None)

    def _on_double_click(self, index) -> None:
        job = self.model.job(index.row())
        if job is not None and job.run_dir:
            self.run_opened.emit(job.run_dir)

    # --- adding jobs --------------------------------------------------------------------
    def add_job(self, spec: JobSpec) -> Job:
        job = self.queue.add(spec)
        self.select(job.id)
        return job

    def open_dialog(self, base: JobSpec | None = None) -> None:
        """The job dialog (filled from ``base``, e.g. a branch of a checkpoint); queues what it accepts."""
        from app.panels.job_dialog import JobDialog

        dlg = JobDialog(self, base=base, runners=getattr(self.runner, "runners", ("local",)))
        if dlg.exec() != QDialog.DialogCode.Accepted:
            return
        try:
            base = dlg.job_spec()
            axes = dlg.sweep_axes()
        except SMPError as exc:
            self.error.emit(str(exc))
            return
        if axes is None:
            self.add_job(base)
        else:
            self.queue.add_sweep(base, *axes)
