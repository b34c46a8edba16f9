# The public forge's CI: what .ci/run runs (make test: every test, the board builds
# included), then the Verilog export and the board bitstreams as artifacts.
name: ci
on:
  push:
  pull_request:

jobs:
  test:
    runs-on: ubuntu-24.04
    timeout-minutes: 40
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
          cache: pip
          cache-dependency-path: pyproject.toml
      - name: YoWASP compiled-module cache
        uses: actions/cache@v4
        with:
          path: ~/.cache/YoWASP
          key: yowasp-${{ runner.os }}-${{ hashFiles('pyproject.toml') }}
      - name: Icarus Verilog
        run: sudo apt-get update -qq && sudo apt-get install -y -qq iverilog
      - name: make test (.ci/run)
        run: .ci/run
      - name: make verilog
        run: make verilog
      - name: make bitstream BOARD=ulx3s
        run: make bitstream BOARD=ulx3s
      # The whole logger needs more logic cells than an iCE40UP5K has (docs/boards.md,
      # "iCEBreaker"); the step runs so its report shows by how much.
      - name: make bitstream BOARD=icebreaker (does not fit a UP5K yet)
        run: make bitstream BOARD=icebreaker
        continue-on-error: true
      - uses: actions/upload-artifact@v4
        if: always()
        with:
          name: gateware
          path: |
            build/verilog/
            build/bitstream/*/report.*
            build/bitstream/*/*.bit
            build/bitstream/*/*.bin
            build/bitstream/*/*.tim
