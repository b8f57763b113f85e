"""The benchmarks' Python peers, installed with pip into one virtual environment (bench/.venv) on first use, so
that a benchmark never depends on what the machine's own Python happens to have."""
import importlib
import os
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
VENV = os.path.join(HERE, ".venv")


def ensure(modules, packages):
    """Imports `modules`, or installs `packages` into bench/.venv and runs the calling script again there."""
    try:
        for module in modules:
            importlib.import_module(module)
        return
    except ImportError:
        pass
    python = os.path.join(VENV, "bin", "python3")
    if os.environ.get("CARINA_PEERS_VENV") == VENV:
        raise SystemExit(f"the peers {packages} could not be installed into {VENV}")
    if not os.path.exists(python):
        subprocess.run([sys.executable, "-m", "venv", VENV], check=True)
    subprocess.run([python, "-m", "pip", "install", "-q", *packages], check=True, stdout=sys.stderr)
    env = dict(os.environ, CARINA_PEERS_VENV=VENV)
    os.execve(python, [python, *sys.argv], env)
