# Build the wheel and run the install smoke (scripts/smoke_install.sh) on Linux, Windows and
# macOS for every supported Python. Written on a Linux machine; it has NOT been run on GitHub
# (nothing here could run Windows or macOS): the first run is the first test of those systems.
name: install-smoke

on:
  push:
  pull_request:
  workflow_dispatch:

jobs:
  smoke:
    strategy:
      fail-fast: false
      matrix:
        os: [ubuntu-latest, windows-latest, macos-latest]
        python: ["3.11", "3.12", "3.13"]
    runs-on: ${{ matrix.os }}
    timeout-minutes: 30
    defaults:
      run:
        shell: bash
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: ${{ matrix.python }}
      - name: Qt's runtime libraries (Linux)
        if: runner.os == 'Linux'
        run: |
          sudo apt-get update -qq
          sudo apt-get install -y -qq libegl1 libgl1 libxkbcommon0 libfontconfig1 libdbus-1-3
      - name: Install smoke (sdist -> wheel -> fresh venv -> tools run outside the checkout)
        env:
          SMOKE_KEEP: "1"
          SMOKE_DIR: ${{ runner.temp }}/compass-smoke
        run: bash scripts/smoke_install.sh python
      - name: Keep the wheel and the logs
        if: always()
        uses: actions/upload-artifact@v4
        with:
          name: smoke-${{ matrix.os }}-py${{ matrix.python }}
          path: |
            ${{ runner.temp }}/compass-smoke/py*/dist/*
            ${{ runner.temp }}/compass-smoke/py*/log.txt
          if-no-files-found: ignore
