"""Regenerate the Python protobuf modules from schemas/proto (run: uv run python schemas/tools/generate.py).

The generated files are committed so that installing the package needs no compiler; a test checks that they are
current, so editing a .proto without regenerating fails CI.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

SCHEMAS = Path(__file__).resolve().parents[1]
PROTO_ROOT = SCHEMAS / "proto"
OUT_ROOT = SCHEMAS / "src"


def proto_files() -> list[Path]:
    return sorted(PROTO_ROOT.rglob("*.proto"))


def generate(out_root: Path) -> list[Path]:
    from grpc_tools import protoc

    files = [str(p.relative_to(PROTO_ROOT)) for p in proto_files()]
    args = ["protoc", f"-I{PROTO_ROOT}", f"--python_out={out_root}", f"--pyi_out={out_root}", *files]
    if protoc.main(args) != 0:
        raise SystemExit(f"protoc failed on {files}")
    generated = []
    for rel in files:
        stem = Path(rel).with_suffix("")
        for suffix in ("_pb2.py", "_pb2.pyi"):
            generated.append(out_root / f"{stem}{suffix}")
    for package_dir in {p.parent for p in generated}:
        d = package_dir
        while d != out_root:
            (d / "__init__.py").touch()
            d = d.parent
    return generated


def is_current() -> bool:
    with tempfile.TemporaryDirectory() as tmp:
        fresh = generate(Path(tmp))
        for path in fresh:
            committed = OUT_ROOT / path.relative_to(tmp)
            if not committed.exists() or committed.read_bytes() != path.read_bytes():
                return False
    return True


if __name__ == "__main__":
    if "--check" in sys.argv:
        sys.exit(0 if is_current() else 1)
    for p in generate(OUT_ROOT):
        print(p.relative_to(SCHEMAS))
