"""``python -m nqcs``: the ``nqcs`` command line."""
from .cli import app

app(prog_name="nqcs")
