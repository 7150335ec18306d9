"""The mutations of scripts/fuzz_cli.py: hostile values, and edits of each kind of input
(text, TOML, CSV, JSON, URDF, YAML, a matrix file, command-line arguments), all drawn from a
seeded ``random.Random``."""

from __future__ import annotations

import json
import random
import re
import tomllib

import tomli_w

HOSTILE_NUMBERS = ("nan", "inf", "-inf", "-0", "1e308", "1e309", "1e-320", "", " ", "١٢٣",
                   "１", "½", "0x10", "1_0", "1e9", "-1", "0", "99999999999999999999", "pi/0",
                   "sqrt(-1)", "10**10**10", "q1", "\x00", "1,2", ",", "--", "-", "1e-3 2",
                   "true", "NaN", "+inf", "²")  # fmt: skip
HOSTILE_CELLS = (*HOSTILE_NUMBERS, "x" * 200_000, '"1,2"', '"', "1\r2", "q4", "index", "#1")
HOSTILE_TOML = (float("nan"), float("inf"), -0.0, 1e308, 1e-320, 10**30, True, "", "x", [],
                [1, 2], [[1.0]], {}, {"a": 1}, "l9 + 1", "1/0", "l1/(l1-l1)", "1e308*10",
                "10**10**10", "sqrt(-1)", "asin(2)", "__import__('os')", "q1", "l1.real",
                "(" * 60 + "1" + ")" * 60, "nan", "inf", "tan(pi/2)", "atan2(0, 0)",
                "1979-05-27T07:32:00Z")  # fmt: skip
HOSTILE_ATTRIBUTES = ("nan 0 0", "0 0 0", "1e999 0 0", "0 0", "0 0 1 0", "", "a b c", "link1",
                      "inf inf inf", "base_link", "tool0", "missing", "-1e-320", "floating",
                      "1e300 1e300 1e300", "revolute", "fixed", "prismatic")  # fmt: skip
HOSTILE_JSON = (float("nan"), None, True, 1, "x", [], [1, 2, 3], {}, [[1, 0, 0, 0]] * 4,
                [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], {"matrix": 3},
                {"xyz": [0, 0, 0], "rpy": [0, 0, float("inf")]}, {"xyz": "a", "rpy": []},
                [[1e308] * 4] * 4)  # fmt: skip
HOSTILE_YAML = (".nan", ".inf", "~", "yes", "[1, 2]", "{a: 1}", "*a", "!!binary AAAA", "1e309",
                "'1'", "", "0o17", "!!python/object:os.system ls")  # fmt: skip


def mutate_text(rng: random.Random, data: bytes) -> bytes:
    """One to three edits of lines, characters or bytes; or a cut, a BOM, CR line ends."""
    lines = data.split(b"\n")
    for _ in range(rng.randint(1, 3)):
        i = rng.randrange(len(lines))
        kind = rng.choice(("delete", "dup", "bytes", "chars", "cut", "bom", "cr", "blank"))
        if kind == "delete":
            del lines[i]
            lines = lines or [b""]
        elif kind == "dup":
            lines.insert(i, lines[i])
        elif kind == "bytes":
            j = rng.randint(0, len(lines[i]))
            lines[i] = lines[i][:j] + rng.randbytes(rng.randint(1, 4)) + lines[i][j:]
        elif kind == "chars":
            j = rng.randint(0, len(lines[i]))
            char = rng.choice(("\u2028", "é", "\t", "\\", '"', "\x00", "[", "=", ",", "#"))
            lines[i] = lines[i][:j] + char.encode() + lines[i][j:]
        elif kind == "cut":
            text = b"\n".join(lines)
            return text[: rng.randrange(len(text) or 1)]
        elif kind == "bom":
            lines[0] = b"\xef\xbb\xbf" + lines[0]
        elif kind == "cr":
            return b"\r".join(lines)
        else:
            lines.insert(i, b"")
    return b"\n".join(lines)


def _places(data: object, at: tuple[object, ...] = ()) -> list[tuple[object, ...]]:
    """Every key path in parsed TOML or JSON."""
    out = [at]
    if isinstance(data, dict):
        for key, value in data.items():
            out += _places(value, (*at, key))
    elif isinstance(data, list):
        for i, value in enumerate(data):
            out += _places(value, (*at, i))
    return out


def _edit_tree(rng: random.Random, data: object, hostile: tuple[object, ...]) -> None:
    """Replace, delete or nest wrongly one value of a parsed document, in place."""
    path = rng.choice(_places(data)[1:] or [("x",)])
    parent = data
    for step in path[:-1]:
        parent = parent[step]  # type: ignore[index]
    key = path[-1]
    kind = rng.choice(("replace", "replace", "replace", "delete", "nest", "add"))
    if kind == "delete":
        del parent[key]  # type: ignore[attr-defined]
    elif kind == "nest":
        parent[key] = {"value": parent[key]} if rng.random() < 0.5 else [parent[key]]  # type: ignore[index]
    elif kind == "add" and isinstance(parent, dict):
        parent[rng.choice(("extra", "tool", "base", "name", "flip", "xyz", "matrix"))] = rng.choice(
            hostile
        )
    else:
        parent[key] = rng.choice(hostile)  # type: ignore[index]


def mutate_toml(rng: random.Random, data: bytes) -> bytes:
    """A table file with fields of the wrong type, deleted, nested wrongly or duplicated."""
    if rng.random() < 0.35:
        return mutate_text(rng, data)
    tree = tomllib.loads(data.decode())
    for _ in range(rng.randint(1, 2)):
        _edit_tree(rng, tree, HOSTILE_TOML)
    try:
        text = tomli_w.dumps(tree).encode()
    except (TypeError, ValueError):  # a value TOML cannot hold: a text edit then
        return mutate_text(rng, data)
    if rng.random() < 0.2:  # a duplicated key, which tomllib refuses
        lines = text.split(b"\n")
        keyed = [k for k, line in enumerate(lines) if b" = " in line] or [0]
        k = rng.choice(keyed)
        lines.insert(k, lines[k])
        text = b"\n".join(lines)
    return text


def mutate_csv(rng: random.Random, data: bytes) -> bytes:
    """A CSV with hostile cells, columns dropped or doubled, ragged rows or text edits."""
    rows = [line.split(b",") for line in data.split(b"\n")]
    kind = rng.choice(("cell", "cell", "cell", "column", "double", "ragged", "text", "header"))
    if kind == "text":
        return mutate_text(rng, data)
    data_rows = [k for k, r in enumerate(rows) if r and not r[0].startswith(b"#")]
    header = data_rows[0] if data_rows else 0
    width = len(rows[header])
    if kind == "cell":
        for _ in range(rng.randint(1, 3)):
            r = rng.choice(rows)
            r[rng.randrange(len(r))] = rng.choice(HOSTILE_CELLS).encode()
    elif kind == "column":
        j = rng.randrange(width)
        rows = [r[:j] + r[j + 1 :] for r in rows]
    elif kind == "double":
        j = rng.randrange(width)
        rows = [r[: j + 1] + r[j:] for r in rows]
    elif kind == "ragged":
        r = rng.choice(rows)
        r.extend([b"1"] * rng.randint(1, 2)) if rng.random() < 0.5 else r.pop()
    else:
        names = (b"q1", b"x", b"index", b"Q1", b" q1", b"q9", b"x1", b"roll", b"")
        rows[header] = [rng.choice(names) if rng.random() < 0.3 else c for c in rows[header]]
    return b"\n".join(b",".join(r) for r in rows)


def mutate_json(rng: random.Random, data: bytes) -> bytes:
    """A calibration.json whose frames (mostly) hold wrong values, or a text edit."""
    if rng.random() < 0.3:
        return mutate_text(rng, data)
    tree = json.loads(data)
    target = tree.get("frames", tree) if rng.random() < 0.8 else tree
    _edit_tree(rng, target, HOSTILE_JSON)
    return json.dumps(tree, indent=2).encode()


_ATTRIBUTE = re.compile(rb'(\w+)="([^"]*)"')


def mutate_urdf(rng: random.Random, data: bytes) -> bytes:
    """A URDF cut short, with hostile attributes, attributes or elements dropped, a loop."""
    kind = rng.choice(("attr", "attr", "attr", "drop-attr", "drop-line", "loop", "cut", "text"))
    spans = list(_ATTRIBUTE.finditer(data))
    m = rng.choice(spans)
    if kind == "attr":
        return data[: m.start(2)] + rng.choice(HOSTILE_ATTRIBUTES).encode() + data[m.end(2) :]
    if kind == "drop-attr":
        return data[: m.start()] + data[m.end() :]
    if kind == "loop":  # a joint whose child is the root, or one link two joints' child
        children = [c for c in spans if c.group(0).startswith(b"link=")]
        c = rng.choice(children)
        root = rng.choice((b"base_link", b"world", children[0].group(2)))
        return data[: c.start(2)] + root + data[c.end(2) :]
    if kind == "cut":
        return data[: rng.randrange(len(data))]
    if kind == "drop-line":
        lines = data.split(b"\n")
        del lines[rng.randrange(len(lines))]
        return b"\n".join(lines)
    return mutate_text(rng, data)


def mutate_yaml(rng: random.Random, data: bytes) -> bytes:
    lines = data.split(b"\n")
    for _ in range(rng.randint(1, 2)):
        i = rng.randrange(len(lines))
        match = re.match(rb"^(\s*\w+:\s*)(.*)$", lines[i])
        if match and rng.random() < 0.7:
            lines[i] = match.group(1) + rng.choice(HOSTILE_YAML).encode()
        else:
            return mutate_text(rng, b"\n".join(lines))
    return b"\n".join(lines)


def mutate_matrix(rng: random.Random, data: bytes) -> bytes:
    rows = [line.split(b", ") for line in data.splitlines()]
    if rng.random() < 0.4:
        return mutate_text(rng, data)
    r = rng.choice(rows)
    r[rng.randrange(len(r))] = rng.choice((*HOSTILE_NUMBERS, "c9", "l1**q1", "(" * 80)).encode()
    return b"\n".join(b", ".join(r) for r in rows) + b"\n"


MUTATORS = {"table": mutate_toml, "csv": mutate_csv, "poses": mutate_csv,
            "targets": mutate_csv, "frames": mutate_json, "urdf": mutate_urdf,
            "ur5urdf": mutate_urdf, "yaml": mutate_yaml, "limits": mutate_toml,
            "matrix": mutate_matrix, "calibrated": mutate_toml}  # fmt: skip


def mutate_argument(rng: random.Random, argv: list[str]) -> list[str]:
    """One argument of ``argv`` (not the command) replaced, dropped, doubled or added."""
    argv = list(argv)
    i = rng.randrange(1, len(argv))
    kind = rng.choice(("number", "number", "number", "drop", "double", "extra", "element"))
    if kind == "drop":
        del argv[i]
    elif kind == "double":
        option = next((k for k in range(i, 0, -1) if argv[k].startswith("-")), i)
        argv[option:option] = argv[option : option + 2]
    elif kind == "extra":
        argv.insert(rng.randint(1, len(argv)), rng.choice((*HOSTILE_NUMBERS, "-o", "--q", "-x")))
    elif kind == "element" and "," in argv[i]:
        parts = argv[i].split(",")
        j = rng.randrange(len(parts))
        parts[j] = parts[j].split("=")[0] + "=" * ("=" in parts[j]) + rng.choice(HOSTILE_NUMBERS)
        argv[i] = ",".join(parts)
    elif not argv[i].startswith(("@", "%")):
        argv[i] = rng.choice(HOSTILE_NUMBERS)
    return argv
