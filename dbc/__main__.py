"""``python -m dbc [--check]``: write the generated contract files again (or check them).

``dbc/broach.dbc`` (drive units) and ``dbc/broach_si.dbc`` (engineering units, for cantools)
are written from the machine description ``dbc/machine.toml``, the reference
in ``docs/machine.md`` from its dataclasses, and every product's EDS but the first from the
first (``dbc/eds``); run this after changing any of them.
``--check`` only reports a stale file (exit code 1).
"""

from __future__ import annotations

import argparse

from dbc.dbc_file import DBC_PATH, SI_DBC_PATH, render_dbc
from dbc.eds import PRODUCTS, render_eds
from dbc.machine_docs import DOCS_PATH, render_docs
from dbc.machine_file import load_machine


def main(argv: list[str] | None = None) -> int:
    """Write (or with ``--check`` verify) the generated files."""
    parser = argparse.ArgumentParser(prog="python -m dbc", description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only report stale files")
    args = parser.parse_args(argv)
    stale = []
    docs = DOCS_PATH.read_text(encoding="utf-8") if DOCS_PATH.exists() else ""
    source = PRODUCTS[0].path.read_text(encoding="utf-8")
    machine = load_machine()
    targets = [(DBC_PATH, render_dbc(machine)), (SI_DBC_PATH, render_dbc(machine, si=True)),
               (DOCS_PATH, render_docs(docs)),
               *((product.path, render_eds(source, product)) for product in PRODUCTS[1:])]
    for path, text in targets:
        old = path.read_text(encoding="utf-8") if path.exists() else ""
        if old != text:
            stale.append(path)
            if not args.check:
                path.write_text(text, encoding="utf-8")
    for path in stale:
        print(f"{'stale' if args.check else 'wrote'}: {path}")
    return 1 if stale and args.check else 0


if __name__ == "__main__":
    raise SystemExit(main())
