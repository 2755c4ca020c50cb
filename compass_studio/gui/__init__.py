"""The Compass Studio desktop GUI (PySide6 + pyqtgraph) over the Qt-free model.

`app.run(options)` is what `compass-studio` (no subcommand) calls: it builds the QApplication,
the one qasync event loop and the main window. Importing this package imports nothing (no Qt).
"""
