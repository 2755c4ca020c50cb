"""`compass-studio --version` and `--install-desktop-entry`, through the installed script."""

from __future__ import annotations

import re
from pathlib import Path

from tests.support.cli import run_cli


def test_version_is_one_line_with_protocol_and_abi() -> None:
    proc, _ = run_cli("--version")
    assert proc.returncode == 0, proc.stderr
    assert re.fullmatch(
        r"compass-studio \d+\.\d+\.\d+ \(protocol \d+, firmware ABI \d+\)\n", proc.stdout
    )


def test_desktop_entry_and_icon_go_to_the_xdg_data_folder(tmp_path: Path) -> None:
    proc, _ = run_cli("--install-desktop-entry", env={"XDG_DATA_HOME": str(tmp_path)})
    assert proc.returncode == 0, proc.stderr
    entry = tmp_path / "applications" / "compass-studio.desktop"
    icon = tmp_path / "icons" / "hicolor" / "scalable" / "apps" / "compass-studio.svg"
    text = entry.read_text(encoding="utf-8")
    assert "[Desktop Entry]" in text and "Icon=compass-studio" in text
    exec_line = next(line for line in text.splitlines() if line.startswith("Exec="))
    assert Path(exec_line.removeprefix("Exec=").split()[0]).exists()
    assert icon.read_text(encoding="utf-8").lstrip().startswith("<svg")


def test_a_desktop_entry_that_cannot_be_written_is_one_line_exit_1(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    proc, _ = run_cli("--install-desktop-entry", env={"XDG_DATA_HOME": str(blocker)})
    assert proc.returncode == 1
    assert proc.stderr.count("\n") == 1 and "desktop entry" in proc.stderr
