"""The ``paparazzo`` command: one word for every entry, each a thin door to the module that
``python -m`` runs (which keeps working).

    paparazzo tables --preset smoke          # python -m bench.tables --preset smoke
    paparazzo episode studio jug bb to       # python -m bench.episode studio jug bb to
    paparazzo perf step                      # python -m bench.perf step
    paparazzo sim demo --steps 5             # python -m pz.sim demo --steps 5
"""

from __future__ import annotations

import importlib
import sys

# subcommand -> (the module whose main(argv) it runs, what it does)
COMMANDS = {
    "tables": ("bench.tables", "the paper's tables from the benchmark (make tables)"),
    "episode": ("bench.episode", "one episode to watch: figures, a Rerun recording, a video"),
    "perf": ("bench.perf", "speed and accuracy benchmarks of the parts"),
    "sim": ("pz.sim.__main__", "the simulator: list the scenes and objects, render a demo"),
    "gap": ("bench.gap", "a configuration beside its oracle twin: what registration costs each method"),
    "reacquire": ("bench.reacquire", "how often a lost track is found again, by overlap"),
    "estimators": ("bench.estimators", "each estimator with each gate"),
    "faults": ("bench.faults", "the fault campaign"),
    "keys": ("bench.keys", "regenerate docs/configuration.md's table of every key"),
}


def usage() -> str:
    width = max(map(len, COMMANDS))
    lines = ["usage: paparazzo COMMAND [ARGS...]   (paparazzo COMMAND --help for a command's options)", "",
             "commands:"]
    lines += [f"  {name:<{width}}  {what}" for name, (_, what) in COMMANDS.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage())
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"error: unknown command {name!r}; valid: {', '.join(COMMANDS)}\n\n{usage()}", file=sys.stderr)
        return 2
    module = importlib.import_module(COMMANDS[name][0])
    return module.main(rest)


if __name__ == "__main__":
    sys.exit(main())
