"""Checkpoints dock: a runs folder, its runs, each run's checkpoints with the metrics at that iteration.

A checkpoint that ``python main.py eval`` evaluated shows the evaluation's headline (the
imitation's DTW error, the task's normalized return, success or style accuracy, and the fall
rate) in the Eval column, with the rest in its tooltip, including what the SMP reward paid the
policy for by speed; a run's row shows its latest evaluation.

Architecture: reads run folders only through ``core.jobs.run_dir.RunDir``. Activating a
checkpoint emits ``play_requested(path)``; the main window plays it (``app.policy_player``)
and feeds the live plots. Activating a run emits ``run_opened(path)`` (its training curves).
Selecting two checkpoints (Ctrl/Shift-click) and pressing Compare emits
``compare_requested(path_a, path_b)``: the main window plays both side by side. Export…
writes one selected checkpoint's policy as ONNX (``core.rl.onnx_export``) on the panel's own
background thread, telling the outcome through ``status`` or ``error``.
The runs folder persists in the QSettings the panel is given. The embedded demo's runs
(``resources/demo/runs``, made by ``scripts/make_demo.py``) are listed first as ``demo/...``,
expanded, with the newest demo checkpoint selected, so a fresh install plays a policy on the
first click of Play.
"""
from __future__ import annotations

from pathlib import Path

from PySide6.QtCore import QSettings, Qt, Signal
from PySide6.QtWidgets import (QAbstractItemView, QFileDialog, QHBoxLayout, QHeaderView, QLineEdit, QPushButton,
                               QTreeWidget, QTreeWidgetItem, QVBoxLayout, QWidget)

from app.background import BackgroundWork
from core.jobs.run_dir import RunDir
from core.paths import PROJECT_ROOT, RESOURCES

ROOT_KEY = "checkpoints/runs_root"
EXPORT_KEY = "checkpoints/export_folder"
PATH_ROLE = Qt.ItemDataRole.UserRole
KIND_ROLE = Qt.ItemDataRole.UserRole + 1
SHOWN_METRICS = ("reward_total_mean", "reward_task_mean", "reward_prior_mean")
MAX_DEPTH = 3
DEMO_RUNS = RESOURCES / "demo" / "runs"


def is_run_dir(p: Path) -> bool:
    return (p / "spec.json").is_file() or (p / "events.jsonl").is_file() or (p / "checkpoints").is_dir()


def find_runs(root: Path, depth: int = MAX_DEPTH) -> list[Path]:
    """Run folders at most ``depth`` levels under ``root`` (a run folder is not searched inside)."""
    if not root.is_dir():
        return []
    if is_run_dir(root):
        return [root]
    out: list[Path] = []
    if depth <= 0:
        return out
    try:
        children = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    except OSError:
        return out
    for c in children:
        out += find_runs(c, depth - 1)
    return out


def _inside(path: Path, folder: Path) -> bool:
    try:
        path.resolve().relative_to(folder.resolve())
        return True
    except (ValueError, OSError):
        return False


def _fmt(v) -> str:
    return f"{v:.4g}" if isinstance(v, (int, float)) and not isinstance(v, bool) else ""


def _num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def eval_headline(ev: dict) -> str:
    """One line for the Eval column: the metric the experiment is judged by, and the falls."""
    parts = []
    if _num(ev.get("dtw_position_error")):
        parts.append(f"DTW {ev['dtw_position_error']:.3f} m")
    elif _num(ev.get("normalized_task_return")):
        parts.append(f"return {ev['normalized_task_return']:.3f}")
    if _num(ev.get("success_rate")):
        parts.append(f"success {ev['success_rate']:.0%}")
    if _num(ev.get("style_accuracy")):
        parts.append(f"style {ev['style_accuracy']:.0%}")
    if _num(ev.get("fall_rate")):
        parts.append(f"falls {ev['fall_rate']:.0%}")
    return ", ".join(parts)


def eval_details(ev: dict) -> str:
    """The tooltip: every number the evaluation reported that a reader compares runs by."""
    rows = [("episodes", ev.get("episodes"), "{}"), ("normalized task return", ev.get("normalized_task_return"), "{:.3f}"),
            ("task reward per step lived", ev.get("task_reward_per_step"), "{:.3f}"),
            ("episode length (steps)", ev.get("episode_length"), "{:.0f}"), ("falls", ev.get("fall_rate"), "{:.0%}"),
            ("falls within the first second", ev.get("fall_within_1s_rate"), "{:.0%}"),
            ("success", ev.get("success_rate"), "{:.0%}"), ("ever succeeded", ev.get("success_ever_rate"), "{:.0%}"),
            ("DTW position error (m)", ev.get("dtw_position_error"), "{:.3f}"),
            ("standing still would score (m)", ev.get("dtw_standing_still"), "{:.3f}"),
            ("style accuracy", ev.get("style_accuracy"), "{:.0%}")]
    lines = [f"Evaluated at iteration {ev.get('iteration', '?')}"]
    lines += [f"{name}: {fmt.format(v)}" for name, v, fmt in rows if _num(v)]
    bins = [b for b in ("still", "slow", "moving") if _num(ev.get(f"prior_windows_{b}"))]
    if bins:
        lines.append("SMP reward by speed (share: SDS loss, reward):")
        for b in bins:
            loss, r = ev.get(f"prior_sds_loss_{b}"), ev.get(f"prior_reward_{b}")
            lines.append(f"  {b} {ev[f'prior_windows_{b}']:.0%}" + (f": {loss:.3f}" if _num(loss) else "")
                         + (f", r {r:.3f}" if _num(r) else ""))
    n = ev.get("speed_tracking_bins")
    if isinstance(n, int) and not isinstance(n, bool) and n > 0:
        lines.append("Speed reached by goal speed (m/s: mean ± spread, task reward):")
        for i in range(n):
            b = f"speed_tracking_{i}"
            lo, hi, v, sd, r = (ev.get(f"{b}_{k}") for k in ("goal_low", "goal_high", "speed", "speed_std", "task_reward"))
            if _num(lo) and _num(hi):
                lines.append(f"  goal {lo:g}-{hi:g}: " + (f"{v:.2f} ± {sd:.2f}, r {r:.2f}"
                                                          if _num(v) and _num(sd) and _num(r) else "no steps"))
    return "\n".join(lines)


def run_origin(spec: dict | None) -> str:
    """The run's seed and the code it trained with, from its spec.json: what reproduces it."""
    if not spec:
        return ""
    seed = (spec.get("config") or {}).get("seed")
    code = spec.get("code") or {}
    commit = code.get("commit")
    where = ("code " + commit[:10] + (" with uncommitted changes" if code.get("dirty") else "")) if commit \
        else "code version not recorded"
    return f"seed {seed}, {where}" if seed is not None else where


def evals_by_checkpoint(history: list[dict]) -> dict[str, dict]:
    """The newest evaluation of each checkpoint file name (``iter_000100.safetensors``, ``best...``)
    in a run's evaluation history, oldest first."""
    out: dict[str, dict] = {}
    for ev in history:
        name = Path(str(ev.get("checkpoint", ""))).name
        if name:
            out[name] = ev
    return out


class CheckpointsPanel(QWidget):
    play_requested = Signal(str)
    run_opened = Signal(str)
    compare_requested = Signal(str, str)
    branch_requested = Signal(str)  # a checkpoint to queue a training from (init_from)
    error = Signal(str)  # a request the panel cannot carry out, for the status bar
    status = Signal(str)  # what finished (an export), for the status bar

    def __init__(self, settings: QSettings, parent=None):
        super().__init__(parent)
        self.settings = settings
        self.root_edit = QLineEdit(str(settings.value(ROOT_KEY, str(PROJECT_ROOT / "runs"))))
        browse = QPushButton("…")
        browse.setFixedWidth(28)
        refresh = QPushButton("Refresh")
        self.play_button = QPushButton("Play ▶")
        self.curves_button = QPushButton("Curves")
        self.compare_button = QPushButton("Compare ▶▶")
        self.compare_button.setToolTip("Select two checkpoints (Ctrl+click) to play them side by side "
                                       "from the same initial state")
        self.compare_button.setEnabled(False)
        self.branch_button = QPushButton("Branch…")
        self.branch_button.setToolTip("Queue a training that starts from the selected checkpoint (its weights, "
                                      "optimizers and normalizers) at settings you choose: a fine-tuning, or "
                                      "the same run at a lower learning rate")
        self.branch_button.setEnabled(False)
        self.export_button = QPushButton("Export…")
        self.export_button.setToolTip("Write the selected checkpoint's policy as an ONNX model (raw observations "
                                      "in; the mean action and its PD targets out), for an engine or tool outside "
                                      "the studio")
        self.export_button.setEnabled(False)
        self.work = BackgroundWork(self)
        self.work.done.connect(lambda _label, out: self.status.emit(
            f"Exported {Path(out['checkpoint']).parent.parent.name}/{Path(out['checkpoint']).name} "
            f"(iteration {out['iteration']}) to {out['onnx']}"))
        self.work.failed.connect(lambda _label, reason: self.error.emit(f"Export failed: {reason}"))
        self.work.busy_changed.connect(lambda _busy: self._on_selection())
        top = QHBoxLayout()
        top.addWidget(self.root_edit, 1)
        top.addWidget(browse)
        self.tree = QTreeWidget()
        self.tree.setHeaderLabels(["Run / checkpoint", "Status", "Iter", "Total", "Task", "Prior", "Eval"])
        self.tree.setColumnWidth(0, 220)
        # Run names share long prefixes (target_speed_task08_cpu, ..._seed1): keep both ends in view.
        self.tree.setTextElideMode(Qt.TextElideMode.ElideMiddle)
        for col in range(1, 7):  # the numbers are short: each column as wide as its widest, never clipped
            self.tree.header().setSectionResizeMode(col, QHeaderView.ResizeMode.ResizeToContents)
        self.tree.setSelectionMode(QAbstractItemView.SelectionMode.ExtendedSelection)
        buttons = QHBoxLayout()
        for b in (refresh, self.curves_button, self.branch_button, self.export_button, self.compare_button,
                  self.play_button):
            buttons.addWidget(b)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(2, 2, 2, 2)
        lay.addLayout(top)
        lay.addWidget(self.tree, 1)
        lay.addLayout(buttons)

        browse.clicked.connect(self._choose_root)
        refresh.clicked.connect(self.refresh)
        self.root_edit.editingFinished.connect(lambda: self.set_root(self.root_edit.text()))
        self.play_button.clicked.connect(self._play_selected)
        self.curves_button.clicked.connect(self._curves_selected)
        self.compare_button.clicked.connect(self._compare_selected)
        self.branch_button.clicked.connect(self._branch_selected)
        self.export_button.clicked.connect(self._export_selected)
        self.tree.itemSelectionChanged.connect(self._on_selection)
        self.tree.itemActivated.connect(self._on_activated)
        self.tree.itemDoubleClicked.connect(self._on_activated)
        self.refresh()

    def root(self) -> Path:
        return Path(self.root_edit.text()).expanduser()

    def set_root(self, path: str | Path) -> None:
        self.root_edit.setText(str(path))
        self.settings.setValue(ROOT_KEY, str(path))
        self.refresh()
        if not Path(path).is_dir():  # only the demo is listed: say why the user's runs are not
            self.error.emit(f"{path}: no such folder; only the embedded demo runs are listed")

    def _choose_root(self) -> None:
        d = QFileDialog.getExistingDirectory(self, "Choose a runs folder", str(self.root()))
        if d:
            self.set_root(d)

    def refresh(self) -> None:
        expanded = {self.tree.topLevelItem(i).data(0, PATH_ROLE) for i in range(self.tree.topLevelItemCount())
                    if self.tree.topLevelItem(i).isExpanded()}
        current = self.tree.currentItem().data(0, PATH_ROLE) if self.tree.currentItem() else None
        first_fill = self.tree.topLevelItemCount() == 0 and current is None
        self.tree.clear()
        root = self.root()
        demo_runs = [] if _inside(root, DEMO_RUNS) else find_runs(DEMO_RUNS)
        for run in demo_runs:
            item = self._run_item(run, DEMO_RUNS, prefix="demo/")
            item.setToolTip(0, f"{run}\nThe embedded demo (resources/demo/README.md says how it was made)")
            self.tree.addTopLevelItem(item)
            item.setExpanded(first_fill or str(run) in expanded)
        for run in find_runs(root):
            item = self._run_item(run, root)
            self.tree.addTopLevelItem(item)
            item.setExpanded(str(run) in expanded)
        if current:
            for it in self._items():
                if it.data(0, PATH_ROLE) == current:
                    self.tree.setCurrentItem(it)
        elif first_fill and demo_runs and self.tree.topLevelItem(0).childCount():
            self.tree.setCurrentItem(self.tree.topLevelItem(0).child(0))  # Play plays the demo

    def _items(self):
        for i in range(self.tree.topLevelItemCount()):
            top = self.tree.topLevelItem(i)
            yield top
            for k in range(top.childCount()):
                yield top.child(k)

    def _run_item(self, run: Path, root: Path, prefix: str = "") -> QTreeWidgetItem:
        rd = RunDir(run)
        rows = {int(r["iteration"]): r for r in rd.metrics() if isinstance(r.get("iteration"), int)}
        last = rows[max(rows)] if rows else {}
        label = prefix + (str(run.relative_to(root)) if run != root else run.name)
        history = rd.evals()  # oldest first; the newest is the run's latest evaluation
        evals = evals_by_checkpoint(history)
        latest = history[-1] if history else None
        status = rd.status()
        if status == "running" and rd.locked() is False:  # no trainer holds the folder: killed or stopped
            status = "stopped"
        item = QTreeWidgetItem([label, status, str(last.get("iteration", "")),
                                *(_fmt(last.get(k)) for k in SHOWN_METRICS),
                                f"{eval_headline(latest)} (iter {latest.get('iteration', '?')})" if latest else ""])
        item.setData(0, PATH_ROLE, str(run))
        item.setData(0, KIND_ROLE, "run")
        origin = run_origin(rd.read_spec())
        item.setToolTip(0, f"{run}\n{origin}" if origin else str(run))
        if item.text(1) == "failed":  # why, where the status says it
            last = (rd.events() or [{}])[-1]
            why = last.get("message") or "no reason recorded"
            item.setToolTip(1, f"failed at iteration {last.get('iteration', '?')}: {why}")
        if latest:
            item.setToolTip(6, eval_details(latest))
        cks = [(it, p) for it, p in rd.list_checkpoints()]
        if rd.best_path.is_file():
            cks.append((None, rd.best_path))
        for it, p in reversed(cks):
            row = rows.get(it, {}) if it is not None else {}
            ev = evals.get(p.name)
            child = QTreeWidgetItem([p.name if it is None else f"iter {it}", "best" if it is None else "",
                                     "" if it is None else str(it), *(_fmt(row.get(k)) for k in SHOWN_METRICS),
                                     eval_headline(ev) if ev else ""])
            if ev:
                child.setToolTip(6, eval_details(ev))
            child.setData(0, PATH_ROLE, str(p))
            child.setData(0, KIND_ROLE, "checkpoint")
            child.setToolTip(0, f"{p}\nDouble-click to play the policy")
            item.addChild(child)
        return item

    def checkpoint_items(self) -> list[QTreeWidgetItem]:
        return [it for it in self._items() if it.data(0, KIND_ROLE) == "checkpoint"]

    def _on_activated(self, item: QTreeWidgetItem, _col: int = 0) -> None:
        if item.data(0, KIND_ROLE) == "checkpoint":
            self.play_requested.emit(item.data(0, PATH_ROLE))
        elif item.data(0, KIND_ROLE) == "run":
            self.run_opened.emit(item.data(0, PATH_ROLE))

    def _play_selected(self) -> None:
        item = self.tree.currentItem()
        if item is None:
            self.error.emit("Select a run or one of its checkpoints to play")
            return
        if item.data(0, KIND_ROLE) == "run":  # a run: its newest checkpoint
            if item.childCount():
                item = item.child(0) if item.child(0).text(1) != "best" or item.childCount() == 1 else item.child(1)
            else:
                self.error.emit(f"{item.text(0)} has no checkpoint yet")
                return
        self.play_requested.emit(item.data(0, PATH_ROLE))

    def selected_checkpoints(self) -> list[str]:
        """Paths of the selected checkpoint rows, in tree order."""
        chosen = set(id(i) for i in self.tree.selectedItems())
        return [it.data(0, PATH_ROLE) for it in self.checkpoint_items() if id(it) in chosen]

    def _on_selection(self) -> None:
        chosen = self.selected_checkpoints()
        self.compare_button.setEnabled(len(chosen) == 2)
        self.branch_button.setEnabled(len(chosen) == 1)
        self.export_button.setEnabled(len(chosen) == 1 and not self.work.busy)

    def _branch_selected(self) -> None:
        paths = self.selected_checkpoints()
        if len(paths) == 1:
            self.branch_requested.emit(paths[0])

    def _export_selected(self) -> None:
        paths = self.selected_checkpoints()
        if len(paths) != 1:
            return
        ckpt = Path(paths[0])
        run = ckpt.parent.parent
        folder = Path(str(self.settings.value(EXPORT_KEY, str(Path.home()))))
        out, _ = QFileDialog.getSaveFileName(self, "Export the policy as ONNX",
                                             str(folder / f"{run.name}_{ckpt.stem}.onnx"), "ONNX model (*.onnx)")
        if not out:
            return
        if not out.lower().endswith(".onnx"):
            out += ".onnx"
        self.settings.setValue(EXPORT_KEY, str(Path(out).parent))

        def export():
            from core.rl.onnx_export import export_onnx
            return export_onnx(run, out, checkpoint=str(ckpt), quiet=False)  # quieting is process-wide

        if self.work.start(f"export {ckpt.name}", export):
            self.status.emit(f"Exporting {run.name}/{ckpt.name} to {out}…")

    def _compare_selected(self) -> None:
        paths = self.selected_checkpoints()
        if len(paths) == 2:
            self.compare_requested.emit(*paths)

    def _curves_selected(self) -> None:
        item = self.tree.currentItem()
        while item is not None and item.parent() is not None:
            item = item.parent()
        if item is not None:
            self.run_opened.emit(item.data(0, PATH_ROLE))
