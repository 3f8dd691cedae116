"""Untrusted XML, parsed with defusedxml: entity declarations (the "billion laughs" bomb),
external entities and oversized files are refused before they cost time or memory.

Elements keep the line they start on, so every problem can be reported as ``file:line``.
"""
from __future__ import annotations

from pathlib import Path
from xml.etree.ElementTree import Element, ParseError, TreeBuilder

import defusedxml
from defusedxml.ElementTree import DefusedXMLParser

MAX_XML_BYTES = 4 * 1024 * 1024  # a VMRD annotation is about 2 kB
MAX_DEPTH = 32  # annotation/object/bndbox/xmin is 4 deep; 100 000 nested tags take seconds


class XmlProblem(ValueError):
    def __init__(self, line: int, message: str) -> None:
        self.line = line
        super().__init__(message)


class _LineTreeBuilder(TreeBuilder):
    """A TreeBuilder that notes the line each element starts on."""

    def __init__(self) -> None:
        super().__init__()
        self.lines: dict[Element, int] = {}
        self.parser: DefusedXMLParser | None = None
        self.depth = 0

    def start(self, tag, attrs):  # type: ignore[override]
        element = super().start(tag, attrs)
        line = self.parser.parser.CurrentLineNumber if self.parser else 0
        self.lines[element] = line
        self.depth += 1
        if self.depth > MAX_DEPTH:
            raise XmlProblem(line, f"elements nested at most {MAX_DEPTH} deep")
        return element

    def end(self, tag):  # type: ignore[override]
        self.depth -= 1
        return super().end(tag)


def parse_xml(path: Path) -> tuple[Element, dict[Element, int]]:
    """The root element of ``path`` and each element's line; raises XmlProblem."""
    path = Path(path)
    size = path.stat().st_size
    if size > MAX_XML_BYTES:
        raise XmlProblem(0, f"an XML file of at most {MAX_XML_BYTES // 1024} kB, got {size // 1024} kB")
    builder = _LineTreeBuilder()
    parser = DefusedXMLParser(target=builder, forbid_dtd=False, forbid_entities=True,
                              forbid_external=True)
    builder.parser = parser
    try:
        parser.feed(path.read_bytes())
        root = parser.close()
    except XmlProblem:
        raise
    except ParseError as exc:
        line = exc.position[0] if getattr(exc, "position", None) else 0
        raise XmlProblem(line, f"malformed XML ({exc})") from None
    except defusedxml.DefusedXmlException as exc:
        expat = getattr(parser, "parser", None)
        line = expat.CurrentLineNumber if expat is not None else 0
        what = f"{type(exc).__name__} {getattr(exc, 'name', '') or ''}".strip()
        raise XmlProblem(line, f"refused unsafe XML ({what}): entity declarations and external "
                               "references are not allowed") from None
    return root, builder.lines
