#!/usr/bin/env python3
"""Reads Sonotwin's files with the field's own Python packages (for tests/interop_files.rs).

Usage:
  interop_files.py safetensors DIR
      Loads every DIR/*.safetensors with `safetensors.numpy` and checks it against the
      `[checksums]` table of DIR/<name>.toml: the same tensor names, dtypes and shapes, the same
      SHA-256 of name, dtype, shape and bytes (checkpoints/README.md), every float finite.
  interop_files.py snippet FILE MARKER [ROOT TID]
      Runs the ```python block of FILE (Rust `//!` doc lines or Markdown) that contains MARKER,
      with its `root, tid = ...` line pointed at ROOT and TID when given; what it prints is
      returned as "stdout".
  interop_files.py schema SCHEMA RESULTS...
      Validates each results file against the JSON Schema (draft 2020-12) with `jsonschema`.
      A file named *.invalid.json must fail validation instead.

Prints one JSON object with what it checked; exits non-zero on the first problem.
"""

import contextlib
import glob
import hashlib
import io
import json
import os
import re
import struct
import sys
import tomllib

import numpy as np

# safetensors dtype names -> numpy.
DTYPES = {
    "F64": np.float64,
    "F32": np.float32,
    "F16": np.float16,
    "I64": np.int64,
    "I32": np.int32,
    "I16": np.int16,
    "I8": np.int8,
    "U8": np.uint8,
    "BOOL": np.bool_,
}


def tensor_sum(name, dtype, shape, data):
    """The per-tensor SHA-256 of checkpoints/README.md, from the bytes numpy holds."""
    h = hashlib.sha256()
    for field in (name.encode(), dtype.encode()):
        h.update(struct.pack("<Q", len(field)) + field)
    h.update(struct.pack("<Q", len(shape)))
    h.update(b"".join(struct.pack("<Q", d) for d in shape))
    h.update(data)
    return h.hexdigest()


def check_safetensors(folder):
    from safetensors import safe_open
    from safetensors.numpy import load_file

    files = sorted(glob.glob(os.path.join(folder, "*.safetensors")))
    if not files:
        sys.exit(f"no .safetensors files in {folder}")
    report = {}
    for path in files:
        tensors = load_file(path)
        with safe_open(path, framework="np") as f:
            keys = sorted(f.keys())
        if sorted(tensors) != keys:
            sys.exit(f"{path}: load_file and safe_open disagree on the tensor names")
        toml_path = path[: -len(".safetensors")] + ".toml"
        sums = {}
        if os.path.exists(toml_path):
            with open(toml_path, "rb") as fh:
                sums = tomllib.load(fh).get("checksums", {})
        if not sums:
            sys.exit(f"{path}: no [checksums] table in {toml_path} to check names and shapes against")
        if sorted(sums) != keys:
            missing = sorted(set(sums) - set(keys))
            extra = sorted(set(keys) - set(sums))
            sys.exit(f"{path}: tensors differ from {toml_path}: missing {missing}, unexpected {extra}")
        params = 0
        for name in keys:
            a = tensors[name]
            want = sums[name]
            if want["dtype"] not in DTYPES or a.dtype != DTYPES[want["dtype"]]:
                sys.exit(f"{path}: `{name}` is {a.dtype}, {toml_path} says {want['dtype']}")
            if list(a.shape) != list(want["shape"]):
                sys.exit(f"{path}: `{name}` has shape {list(a.shape)}, {toml_path} says {want['shape']}")
            if np.issubdtype(a.dtype, np.floating) and not np.isfinite(a).all():
                sys.exit(f"{path}: `{name}` has {int((~np.isfinite(a)).sum())} non-finite values")
            le = np.ascontiguousarray(a).astype(a.dtype.newbyteorder("<"), copy=False)
            got = tensor_sum(name, want["dtype"], list(a.shape), le.tobytes())
            if got != want["sha256"]:
                sys.exit(f"{path}: `{name}` bytes differ from the sum in {toml_path}")
            params += int(a.size)
        report[os.path.basename(path)] = {"tensors": len(keys), "parameters": params}
    return {"safetensors": report}


def python_block(path, marker):
    text = open(path, encoding="utf-8").read()
    lines = []
    for line in text.splitlines():
        m = re.match(r"^\s*//[!/] ?(.*)$", line)
        lines.append(m.group(1) if m else line)
    doc = "\n".join(lines)
    blocks = re.findall(r"```python\n(.*?)```", doc, flags=re.S)
    hits = [b for b in blocks if marker in b]
    if len(hits) != 1:
        sys.exit(f"{path}: expected one ```python block containing {marker!r}, found {len(hits)}")
    return hits[0]


def run_snippet(path, marker, root=None, tid=None):
    code = python_block(path, marker)
    if root is not None:
        pattern = re.compile(r"^root, tid = .*$", flags=re.M)
        if not pattern.search(code):
            sys.exit(f"{path}: the snippet has no `root, tid = ...` line to point at the dataset")
        code = pattern.sub(f"root, tid = {root!r}, {tid!r}", code)
    scope = {}
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        exec(compile(code, f"{path} (python block)", "exec"), scope)
    out = {"snippet": path, "ran": True, "stdout": printed.getvalue()}
    # What the snippet leaves behind, for the Rust side to check against the format.
    for name in ("frames", "t", "xyz", "quat_xyzw"):
        if name in scope:
            a = np.asarray(scope[name])
            out[name] = {"dtype": str(a.dtype), "shape": list(a.shape)}
    if "quat_xyzw" in scope:
        out["max_quat_norm_error"] = float(np.abs(np.linalg.norm(scope["quat_xyzw"], axis=1) - 1).max())
    if "t" in scope:
        out["t_strictly_increasing"] = bool((np.diff(scope["t"]) > 0).all())
    if "meta" in scope:
        out["meta"] = {k: v for k, v in scope["meta"].items() if isinstance(v, (str, int, float))}
    return out


def check_schema(schema_path, results):
    import jsonschema

    schema = json.load(open(schema_path))
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    validator = cls(schema)
    from importlib.metadata import version

    out = {"validator": cls.__name__, "jsonschema": version("jsonschema"), "files": {}}
    for path in results:
        errors = sorted(validator.iter_errors(json.load(open(path))), key=lambda e: list(e.path))
        expect_invalid = path.endswith(".invalid.json")
        if expect_invalid and not errors:
            sys.exit(f"{path}: expected to fail validation, but it is valid")
        if not expect_invalid and errors:
            shown = "\n".join(f"  at /{'/'.join(map(str, e.path))}: {e.message[:300]}" for e in errors[:5])
            sys.exit(f"{path}: {len(errors)} schema error(s):\n{shown}")
        out["files"][os.path.basename(path)] = {
            "valid": not errors,
            "errors": [f"/{'/'.join(map(str, e.path))}: {e.message[:200]}" for e in errors[:3]],
        }
    return out


def main():
    args = sys.argv[1:]
    if args[:1] == ["safetensors"] and len(args) == 2:
        out = check_safetensors(args[1])
    elif args[:1] == ["snippet"] and len(args) in (3, 5):
        out = run_snippet(*args[1:])
    elif args[:1] == ["schema"] and len(args) >= 3:
        out = check_schema(args[1], args[2:])
    else:
        sys.exit(__doc__)
    json.dump(out, sys.stdout)
    print()


if __name__ == "__main__":
    main()
