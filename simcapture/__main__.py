"""``python -m simcapture COMMAND``: entry point for the package's tools.

Commands: ``doctor`` (what works on this machine). The stages have their own entry points:
``python -m simcapture.render``, ``python -m simcapture.optics report``, ``python -m simcapture.dataset``.
"""

import sys


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    commands = {"doctor": "simcapture.doctor"}
    if not argv or argv[0] not in commands:
        print(f"usage: python -m simcapture {{{','.join(commands)}}} [options]", file=sys.stderr)
        return 2
    import importlib

    return importlib.import_module(commands[argv[0]]).main(argv[1:])


if __name__ == "__main__":
    raise SystemExit(main())
