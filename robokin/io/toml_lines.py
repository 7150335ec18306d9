"""Where the sections and keys of a TOML file are, by line, for the errors that name them (the
``tomllib`` reader gives the values without their lines)."""

from __future__ import annotations

import re


class TomlLines:
    """The lines of the sections and keys of TOML text, for error messages: ``of(section,
    index, key)`` is the line of ``key`` in the ``index``-th ``[section]`` (or ``[[section]]``),
    of the section itself without a key, None where neither is found."""

    # Each pattern matches in time linear in the line: no two parts of one can take the
    # same characters (a 150 000-character line once took 25 s to backtrack through).
    _HEADER = re.compile(r"\[(\[?)([A-Za-z0-9_.\"' -]*)\]\]?[ \t]*(#.*)?")
    _KEY = re.compile(r"\"?([A-Za-z0-9_-]+)\"?[ \t]*=")

    def __init__(self, text: str) -> None:
        self.sections: dict[tuple[str, int], int] = {}
        self.keys: dict[tuple[str, int, str], int] = {}
        counts: dict[str, int] = {}
        section, index = "", 0
        for number, raw in enumerate(text.splitlines(), start=1):
            line = raw.strip()
            header = self._HEADER.fullmatch(line)
            if header and header.group(2).strip():
                section = header.group(2).strip().strip("\"'")
                index = counts.get(section, -1) + 1 if header.group(1) == "[" else 0
                counts[section] = index
                self.sections.setdefault((section, index), number)
                continue
            key = self._KEY.match(line)
            if key:
                self.keys.setdefault((section, index, key.group(1)), number)

    def of(self, section: str, index: int = 0, key: str | None = None) -> int | None:
        if key is not None and (section, index, key) in self.keys:
            return self.keys[(section, index, key)]
        if key is not None and (section == "" or index == 0):  # a table: [key], [section.key]
            line = self._table(f"{section}.{key}" if section else key)
            if line is not None or section == "":
                return line
        if (section, index) in self.sections:
            return self.sections[(section, index)]
        # an inline table (``tool = {...}``, ``joints = [{...}]``): the line of its key
        return self.keys.get(("", 0, section))

    def _table(self, name: str) -> int | None:
        """The line of the header ``[name]``, else of the first one beneath it
        (``[name.sub]``, which is all a writer such as tomli_w gives a table holding only
        tables), else None."""
        if (name, 0) in self.sections:
            return self.sections[(name, 0)]
        below = [line for (header, _), line in self.sections.items()
                 if header.startswith(name + ".")]  # fmt: skip
        return min(below, default=None)


_POSITION = re.compile(r"\s*\(at line (\d+), column \d+\)|\s*\(at end of document\)")


def syntax_error(exc: Exception, text: str) -> tuple[str, int]:
    """What ``tomllib`` says is wrong with ``text`` (its ``TOMLDecodeError``), without the
    position it appends, and the line of the problem: the one it names, the last line of the
    text for an error at the end of the document."""
    message = str(exc)
    match = _POSITION.search(message)
    line = int(match.group(1)) if match and match.group(1) else max(1, len(text.splitlines()))
    return _POSITION.sub("", message), line
