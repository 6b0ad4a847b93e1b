"""Print the dependencies in ./pyproject.toml, one per line, for pip -r.

    requirements.py                  every dependency
    requirements.py NAME...          only the named ones (the router's small set)
    requirements.py --torch cpu      only torch, pinned to its CPU build (version +cpu)
    requirements.py --torch cuda     only torch, pinned to PyPI's own Linux wheel, its CUDA build
"""
import re
import sys
import tomllib

with open("pyproject.toml", "rb") as f:  # the project's, in the current folder
    deps = tomllib.load(f)["project"]["dependencies"]


def name(req: str) -> str:
    return re.split(r"[<>=!~ \[;]", req, maxsplit=1)[0].lower()


args = sys.argv[1:]
if args[:1] == ["--torch"]:
    if args[1:] not in (["cpu"], ["cuda"]):
        sys.exit(f"requirements.py: --torch takes cpu or cuda, got {args[1:]}")
    torch = next(d for d in deps if name(d) == "torch")
    if "==" not in torch:
        sys.exit(f"requirements.py: torch must be pinned with == in pyproject.toml, got {torch!r}")
    print(torch.replace(" ", "") + ("+cpu" if args[1] == "cpu" else ""))
else:
    wanted = {a.lower() for a in args}
    missing = wanted - {name(d) for d in deps}
    if missing:
        sys.exit(f"requirements.py: not dependencies of the project: {sorted(missing)}")
    print("\n".join(d for d in deps if not wanted or name(d) in wanted))
