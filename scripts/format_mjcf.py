"""Format MJCF files the way MuJoCo Menagerie formats its models, or check that they are.

The rules (those of Menagerie's format_xml script): 2-space indentation; attribute values in
double quotes, runs of whitespace inside a value collapsed to one space; an element without
children or text written self-closing, ``<geom .../>``; a tag longer than 120 columns wrapped
greedily, its further attributes on continuation lines indented one level deeper; one blank
line kept between siblings where the file had any; comments kept verbatim, at their element's
indentation. Only the root element is written, so a comment before ``<mujoco>`` would be lost:
the model files keep theirs inside it.

    python scripts/format_mjcf.py --check models/*.xml   # exit 1 if a file is not formatted
    python scripts/format_mjcf.py --write models/*.xml   # rewrite the files in place

`format_mjcf` is the formatter; tests/test_model_files_menagerie.py checks that the model files
are its fixed point.
"""

from __future__ import annotations

import argparse
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

INDENT = "  "
WIDTH = 120


def _value(text: str) -> str:
    """An attribute value, whitespace collapsed and XML-escaped for double quotes."""
    text = " ".join(text.split())
    return (text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
            .replace('"', "&quot;"))


def _open_tag(tag: str, attrib: dict[str, str], depth: int, close: str) -> list[str]:
    """The opening tag (``close`` is ``">"`` or ``"/>"``), wrapped at WIDTH columns."""
    prefix, more = INDENT * depth, INDENT * (depth + 1)
    items = [f'{key}="{_value(value)}"' for key, value in attrib.items()]
    line = f"{prefix}<{tag}" + "".join(f" {item}" for item in items) + close
    if not items or len(line) <= WIDTH:
        return [line]
    lines, current = [], f"{prefix}<{tag}"
    for k, item in enumerate(items):
        candidate = f"{current} {item}"
        limit = WIDTH - (len(close) if k == len(items) - 1 else 0)
        if len(candidate) <= limit:
            current = candidate
        else:
            lines.append(current)
            current = f"{more}{item}"
    lines.append(current + close)
    return lines


def _blank_before(whitespace: str | None) -> bool:
    """Whether the whitespace between two siblings holds a blank line."""
    return bool(whitespace) and whitespace.count("\n") > 1


def _write(node: ET.Element, depth: int, out: list[str]) -> None:
    prefix = INDENT * depth
    if node.tag is ET.Comment:
        out.append(f"{prefix}<!--{node.text or ''}-->")
        return
    children = list(node)
    text = (node.text or "").strip()
    if not children and not text:
        out.extend(_open_tag(node.tag, node.attrib, depth, "/>"))
        return
    out.extend(_open_tag(node.tag, node.attrib, depth, ">"))
    if text and not children:
        out.append(f"{prefix}{INDENT}{text}")
    for k, child in enumerate(children):
        if _blank_before(node.text if k == 0 else children[k - 1].tail):
            out.append("")
        _write(child, depth + 1, out)
    out.append(f"{prefix}</{node.tag}>")


def format_mjcf(source: str) -> str:
    """The MJCF text ``source`` formatted by the rules of the module docstring (a str ending
    in a newline). Raises xml.etree.ElementTree.ParseError for text that is not XML."""
    parser = ET.XMLParser(target=ET.TreeBuilder(insert_comments=True))
    parser.feed(source)
    root = parser.close()
    out: list[str] = []
    _write(root, 0, out)
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Command line: --check (exit 1 naming the unformatted files) or --write."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    mode = ap.add_mutually_exclusive_group(required=True)
    mode.add_argument("--check", action="store_true", help="exit 1 if a file is not formatted")
    mode.add_argument("--write", action="store_true", help="rewrite the files in place")
    ap.add_argument("paths", nargs="+", type=Path)
    args = ap.parse_args(argv)
    unformatted = []
    for path in args.paths:
        text = path.read_text(encoding="utf-8")
        formatted = format_mjcf(text)
        if formatted != text:
            unformatted.append(path)
            if args.write:
                path.write_text(formatted, encoding="utf-8")
    if args.check and unformatted:
        print("not formatted: " + ", ".join(map(str, unformatted)), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
