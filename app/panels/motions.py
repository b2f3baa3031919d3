"""Motions dock: the DeepMimic clips that ship with the install, user folders, and imported files.

Architecture: the panel lists files; it does not play them. Selecting one loads it with
``core.motion.loaders.load_any`` (BVH files retargeted with the chosen map, or the bundled map
that fits) and emits ``motion_loaded(motion, path)``; the main window hands the motion to its
``ClipPlayer``. A file that fails to load (a BVH no map fits, a broken file) leaves the current
clip playing and reports the reason through ``error`` and the panel's message line. User
folders persist in the QSettings the panel is given. Clips made in memory (the prior editor's
samples, ``show_samples``) sit under "Prior samples"; each item holds its ``Motion``, the newest
draw replaces the last, and the first sample plays at once.
"""
from __future__ import annotations

from pathlib import Path

from PySide6.QtCore import QSettings, Qt, Signal
from PySide6.QtWidgets import (QComboBox, QFileDialog, QHBoxLayout, QLabel, QPushButton, QTreeWidget,
                               QTreeWidgetItem, QVBoxLayout, QWidget)

from core.motion.embedded import available_deepmimic_clips
from core.motion.loaders import SUPPORTED, load_any
from core.motion.retarget import available_maps

FOLDERS_KEY = "motions/folders"
MAP_KEY = "motions/retarget_map"
AUTO_MAP = "auto (guess from the skeleton)"
MAX_FILES_PER_FOLDER = 500
PATH_ROLE = Qt.ItemDataRole.UserRole
SAMPLE_ROLE = Qt.ItemDataRole.UserRole + 2  # index into ``samples`` of an in-memory clip; +1 marks folders
SAMPLES_GROUP = "Prior samples"


def motion_files(folder: Path) -> list[Path]:
    """Supported motion files under ``folder`` (recursively, at most MAX_FILES_PER_FOLDER)."""
    out = []
    for p in sorted(folder.rglob("*")):
        if p.is_file() and p.suffix.lower() in SUPPORTED:
            out.append(p)
            if len(out) >= MAX_FILES_PER_FOLDER:
                break
    return out


class MotionsPanel(QWidget):
    motion_loaded = Signal(object, str)  # (Motion, path): whatever plays next, a file or a prior sample
    # A clip the user chose (a file, or a sample they picked), for the prior inspector; not the first sample
    # a Preview plays by itself, which would silently replace the clip they meant to inspect.
    clip_chosen = Signal(object, str)
    error = Signal(str)

    def __init__(self, settings: QSettings, parent=None):
        super().__init__(parent)
        self.settings = settings
        self.tree = QTreeWidget()
        self.tree.setHeaderLabels(["Clip", "Type"])
        self.tree.setColumnWidth(0, 200)
        self.map_box = QComboBox()
        self.map_box.addItem(AUTO_MAP, None)
        for name, path in available_maps().items():
            self.map_box.addItem(name, str(path))
        saved = self.settings.value(MAP_KEY, "")
        if saved:
            i = self.map_box.findText(str(saved))
            if i >= 0:
                self.map_box.setCurrentIndex(i)
        self.message = QLabel()
        self.message.setWordWrap(True)
        self.message.setTextInteractionFlags(Qt.TextInteractionFlag.TextSelectableByMouse)
        add_folder = QPushButton("Add folder…")
        self.remove_folder_button = QPushButton("Remove folder")
        import_button = QPushButton("Import file…")
        row = QHBoxLayout()
        for b in (add_folder, self.remove_folder_button, import_button):
            row.addWidget(b)
        maps = QHBoxLayout()
        maps.addWidget(QLabel("BVH retarget map"))
        maps.addWidget(self.map_box, 1)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(2, 2, 2, 2)
        lay.addWidget(self.tree, 1)
        lay.addLayout(maps)
        lay.addLayout(row)
        lay.addWidget(self.message)

        self.imported_paths: list[str] = []
        self.current_path: str | None = None
        self.samples: list = []  # the latest prior samples (Motion), shown under SAMPLES_GROUP
        self.samples_description = ""
        self.rebuild()
        add_folder.clicked.connect(self._choose_folder)
        self.remove_folder_button.clicked.connect(self._remove_selected_folder)
        import_button.clicked.connect(self._choose_file)
        self.map_box.currentIndexChanged.connect(
            lambda *_: self.settings.setValue(MAP_KEY, self.map_box.currentText()))
        self.tree.itemActivated.connect(self._on_item)
        self.tree.itemClicked.connect(self._on_item)

    # --- the list -----------------------------------------------------------------------
    def folders(self) -> list[str]:
        v = self.settings.value(FOLDERS_KEY, [])
        if isinstance(v, str):
            v = [v] if v else []
        return [str(x) for x in (v or [])]

    def rebuild(self) -> None:
        self.tree.clear()
        dm = QTreeWidgetItem(["DeepMimic clips"])
        self.tree.addTopLevelItem(dm)
        for name, path in available_deepmimic_clips().items():
            dm.addChild(self._file_item(name, path))
        dm.setExpanded(True)
        for folder in self.folders():
            f = QTreeWidgetItem([Path(folder).name or folder])
            f.setToolTip(0, folder)
            f.setData(0, Qt.ItemDataRole.UserRole + 1, folder)
            self.tree.addTopLevelItem(f)
            if not Path(folder).is_dir():
                f.setText(1, "missing")
                continue
            for p in motion_files(Path(folder)):
                f.addChild(self._file_item(str(p.relative_to(folder)), p))
        self.imported = QTreeWidgetItem(["Imported"])
        for p in self.imported_paths:
            self.imported.addChild(self._file_item(Path(p).name, Path(p)))
        self.tree.addTopLevelItem(self.imported)
        self.imported.setExpanded(True)
        self.samples_group: QTreeWidgetItem | None = None
        if self.samples:
            self._fill_samples()

    def _file_item(self, label: str, path: Path) -> QTreeWidgetItem:
        item = QTreeWidgetItem([label, SUPPORTED.get(Path(path).suffix.lower(), "?")])
        item.setData(0, PATH_ROLE, str(path))
        item.setToolTip(0, str(path))
        return item

    def add_folder(self, folder: str | Path) -> None:
        folder = str(Path(folder).resolve())
        folders = self.folders()
        if folder not in folders:
            self.settings.setValue(FOLDERS_KEY, folders + [folder])
        self.rebuild()

    def remove_folder(self, folder: str) -> None:
        self.settings.setValue(FOLDERS_KEY, [f for f in self.folders() if f != folder])
        self.rebuild()

    def _choose_folder(self) -> None:
        d = QFileDialog.getExistingDirectory(self, "Add a motion folder")
        if d:
            self.add_folder(d)

    def _remove_selected_folder(self) -> None:
        item = self.tree.currentItem()
        while item is not None and item.parent() is not None:
            item = item.parent()
        folder = item.data(0, Qt.ItemDataRole.UserRole + 1) if item is not None else None
        if folder:
            self.remove_folder(folder)

    def _choose_file(self) -> None:
        exts = " ".join(f"*{e}" for e in SUPPORTED)
        path, _ = QFileDialog.getOpenFileName(self, "Import a motion file", "", f"Motion files ({exts})")
        if path:
            self.import_file(path)

    # --- loading ------------------------------------------------------------------------
    def retarget_map(self) -> str | None:
        return self.map_box.currentData()

    def import_file(self, path: str | Path) -> bool:
        """Load ``path`` and, if it loads, add it under "Imported"; False (and a message) if it fails."""
        ok = self.load(path)
        if ok and str(path) not in self.imported_paths:
            self.imported_paths.append(str(path))
            self.imported.addChild(self._file_item(Path(path).name, Path(path)))
        return ok

    def load(self, path: str | Path) -> bool:
        path = Path(path)
        self.setCursor(Qt.CursorShape.WaitCursor)
        try:
            motion = load_any(path, retarget_map=self.retarget_map() if path.suffix.lower() == ".bvh" else None)
        except Exception as exc:  # any failure must leave the studio running, with the reason shown
            text = f"Could not load {path.name}: {exc}"
            self.message.setText(text)
            self.error.emit(text)
            return False
        finally:
            self.unsetCursor()
        self.current_path = str(path)
        self._select_path(str(path))
        self.message.setText(f"{motion.name or path.stem}: {motion.num_frames} frames at {motion.fps:.4g} Hz, "
                             f"{motion.duration:.2f} s")
        self.motion_loaded.emit(motion, str(path))
        self.clip_chosen.emit(motion, str(path))
        return True

    def _select_path(self, path: str) -> None:
        stack = [self.tree.topLevelItem(i) for i in range(self.tree.topLevelItemCount())]
        while stack:
            item = stack.pop()
            if item.data(0, PATH_ROLE) == path:
                self.tree.blockSignals(True)
                self.tree.setCurrentItem(item)
                self.tree.blockSignals(False)
                return
            stack += [item.child(i) for i in range(item.childCount())]

    def _on_item(self, item: QTreeWidgetItem, _column: int = 0) -> None:
        index = item.data(0, SAMPLE_ROLE)
        if index is not None:
            self.play_sample(int(index))
            return
        path = item.data(0, PATH_ROLE)
        if path and path != self.current_path:
            self.load(path)

    # --- prior samples (in memory) -----------------------------------------------------------
    def show_samples(self, motions: list, description: str = "") -> None:
        """List ``motions`` under "Prior samples" (replacing the last draw) and play the first."""
        self.samples = list(motions)
        self.samples_description = description
        self._fill_samples()
        if self.samples:
            self.play_sample(0, chosen=False)

    def _fill_samples(self) -> None:
        if self.samples_group is None:
            self.samples_group = QTreeWidgetItem([SAMPLES_GROUP])
            self.tree.addTopLevelItem(self.samples_group)
        g = self.samples_group
        g.takeChildren()
        g.setText(1, f"{len(self.samples)} drawn")
        g.setToolTip(0, self.samples_description)
        for i, m in enumerate(self.samples):
            item = QTreeWidgetItem([m.name or f"sample {i + 1}", "sample"])
            item.setData(0, SAMPLE_ROLE, i)
            item.setToolTip(0, f"{self.samples_description}\n{m.num_frames} frames at {m.fps:.4g} Hz")
            g.addChild(item)
        g.setExpanded(True)

    def sample_items(self) -> list[QTreeWidgetItem]:
        g = self.samples_group
        return [g.child(i) for i in range(g.childCount())] if g is not None else []

    def play_sample(self, index: int, chosen: bool = True) -> None:
        """Play sample ``index``; ``chosen``: the user picked it (it becomes the clip to inspect)."""
        m = self.samples[index]
        self.current_path = f"{SAMPLES_GROUP}/{index}"  # not a file: samples live only in memory
        items = self.sample_items()
        self.tree.blockSignals(True)
        self.tree.setCurrentItem(items[index])
        self.tree.blockSignals(False)
        self.message.setText(f"{m.name}: {m.num_frames} frames at {m.fps:.4g} Hz, {m.duration:.2f} s "
                             f"({self.samples_description})")
        self.motion_loaded.emit(m, "")
        if chosen:
            self.clip_chosen.emit(m, "")
