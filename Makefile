# Each public target does the whole set-up on a fresh Debian machine as root, then its job.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test setup system-packages clean bench

demo: setup
	$(BIN)/manipercept demo --overwrite

test: setup
	$(BIN)/ruff check src tests
	$(BIN)/mypy
	$(BIN)/python -m pytest -n 2 --dist loadfile

bench: setup
	$(BIN)/manipercept bench --out runs/bench

setup: $(STAMP)

# Open3D needs libusb; venv needs python3-venv on Debian. Installed when run as root.
system-packages:
	@if ldconfig -p | grep -q libusb-1.0.so.0 && $(PYTHON) -c "import ensurepip" >/dev/null 2>&1; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 python3-venv python3-pip >/dev/null; \
	else echo "install the Debian packages libusb-1.0-0 and python3-venv (as root: apt-get install libusb-1.0-0 python3-venv)"; exit 1; fi

$(STAMP): pyproject.toml | system-packages
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[test]"
	touch $(STAMP)

clean:
	rm -rf $(VENV) runs
