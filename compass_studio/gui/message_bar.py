"""The message bar under the link banner: errors stay until dismissed (or replaced by a newer
error); an info message never replaces an error: it goes to the status bar instead.

Owns `MessageBar`. GUI thread.
"""

from __future__ import annotations

from PySide6.QtCore import QTimer
from PySide6.QtWidgets import QFrame, QHBoxLayout, QLabel, QPushButton, QSizePolicy, QStatusBar

INFO_MESSAGE_S = 8.0
_STYLES = {
    "error": "#messageBar { background: #ffebe9; } QLabel { color: #cf222e; font-weight: 600; }",
    "info": "#messageBar { background: #ddf4ff; } QLabel { color: #0969da; font-weight: 600; }",
}


class MessageBar(QFrame):
    def __init__(self, status_bar: QStatusBar) -> None:
        super().__init__()
        self.setObjectName("messageBar")
        self._status_bar = status_bar
        self.label = QLabel("")
        self.label.setWordWrap(True)
        # elide into the available width instead of widening the window
        self.label.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Preferred)
        self.dismiss_button = QPushButton("Dismiss")
        self.dismiss_button.clicked.connect(self.dismiss)
        layout = QHBoxLayout(self)
        layout.setContentsMargins(8, 4, 8, 4)
        layout.addWidget(self.label, 1)
        layout.addWidget(self.dismiss_button)
        self.level = ""
        self._timer = QTimer(self)
        self._timer.setSingleShot(True)
        self._timer.timeout.connect(self.dismiss)
        self.setVisible(False)

    def text(self) -> str:
        return self.label.text()

    def show_message(self, level: str, text: str) -> None:
        if level != "error" and self.level == "error":
            self._status_bar.showMessage(text, int(INFO_MESSAGE_S * 1000))
            return
        self.level = "error" if level == "error" else "info"
        self.setStyleSheet(_STYLES[self.level])
        self.label.setText(("⚠ " if self.level == "error" else "") + text)
        self.setVisible(True)
        if self.level == "error":
            self._timer.stop()
        else:
            self._timer.start(int(INFO_MESSAGE_S * 1000))

    def dismiss(self) -> None:
        self._timer.stop()
        self.level = ""
        self.label.setText("")
        self.setVisible(False)
