#!/usr/bin/env python3
"""Check that every Python file of the project parses as Python 3.8 (the boat's interpreter).

Run it with a Python 3.8 interpreter: it compiles each file with that
interpreter's own parser and compiler (not just ast.feature_version). Prints
one line per bad file and exits 1 if there is any.
"""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SKIP = {"build", ".venv", ".venv38", ".git"}


def python_files():
    for p in sorted(ROOT.rglob("*.py")):
        if not SKIP.intersection(p.relative_to(ROOT).parts):
            yield p
    for p in sorted((ROOT / "scripts").glob("*")):
        if p.is_file() and p.suffix == "" and b"python" in p.read_bytes()[:64]:
            yield p


def main():
    if sys.version_info[:2] != (3, 8):
        sys.exit("py38_check must run under Python 3.8, not %s" % sys.version.split()[0])
    bad = 0
    n = 0
    for path in python_files():
        n += 1
        try:
            compile(path.read_bytes(), str(path), "exec", dont_inherit=True)
        except SyntaxError as e:
            bad += 1
            print("%s:%s: not Python 3.8: %s" % (path.relative_to(ROOT), e.lineno, e.msg))
    print("py38_check: %d files, %d do not compile under Python 3.8" % (n, bad))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
