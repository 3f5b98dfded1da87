"""Read a design request as people write it into a design program (program.py).

The request is cleaned first: lower case, number words to digits, misspelt words to the nearest
word the reader knows, and every cell written in any common notation to a placeholder. It is
then cut into parts at words like "and", "then" or "without", where both sides name something to
draw. Each part is read by the rules below, which mark the words they use. Words no rule used and
that are not filler are reported as not understood, with what was understood.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

from msgspec.structs import replace

from llmdrone.actors.planner.draw import DRAWINGS
from llmdrone.actors.planner.program import Program, Reference, Region, ShapeName, Step
from llmdrone.actors.planner.words import (
    AGAIN,
    CORNERS,
    DIRECTIONS,
    EDGE,
    EXISTING,
    FILLER,
    REGIONS,
    SHAPE,
    SHAPE_WORDS,
    SIZE_UNIT,
    THING,
    any_of,
    cleaned,
)
from llmdrone.schemas.messages import Cell

_BLANK = Step(shape="point")
"""A step with every field at its default, to tell which fields another step sets."""

_OF_GRID = r"(?: of the (?:whole |entire )?(?:grid|pad|board))?"
_FULL = any_of(
    rf"(?:the )?(?:full|whole|entire|complete) (?:width|height|length|size|grid|pad|board){_OF_GRID}",
    r"(?:the )?(?:full |whole |entire )?(?:width|height) of the (?:whole |entire |full )?(?:grid|pad|board)",
    r"(?:spanning|spans|span|across|covering|covers|over|filling|fills?) (?:the )?"
    r"(?:whole|entire|full|complete)? ?(?:grid|pad|board|area|width|height)",
    r"as (?:large|big|wide|tall|high|long) as (?:the (?:grid|pad|board)|possible|it can be)",
    r"largest",
    r"biggest",
    r"(?:(?:stretching|stretches|running|runs|reaching|reaches|extending|extends) )?(?:from )?"
    r"(?:edge to edge|side to side|top to bottom|left to right)",
)
"""A size that reaches the grid's edges, one way or both."""
_TOUCHING = (
    r"(?<!not )(?<!without )(?:touch|touches|touching|reach|reaches|reaching|meets|meeting) "
    r"(?:all |every |each |both )?(?:4 )?(?:of )?(?:the )?(?:4 )?(?:side |left and right |top and "
    rf"bottom |outer )?{EDGE}{_OF_GRID}"
)
"""A shape sized to touch the grid's edges."""
_LINE_WORDS = (
    r"(?:full|whole|entire|vertical|horizontal|straight|parallel|separate|solid)(?: height| width| length)?"
)
"""Words that may stand between a count and the rows, columns or lines it counts."""


class Unreadable(Exception):
    """No part of a request could be read."""


@dataclass
class Reading:
    program: Program
    unknown: list[str] = field(default_factory=list)
    """Words of the request no rule understood, in order."""


def read_request(request: str, grid: int) -> Reading:
    """The design program a request means on a grid x grid pad, and the words it did not use.
    Raises Unreadable, with the words it did not use, when nothing could be drawn."""
    text, points = cleaned(request)
    steps: list[Step] = []
    unknown: list[str] = []
    for words, remove in _parts(text):
        part = _Part(words, points, grid)
        found = part.read(steps[-1] if steps else None)
        unknown += part.leftovers()
        steps += [replace(s, remove=True) if remove else s for s in found]
        if remove and found and len(steps) > len(found):
            steps[-len(found) :] = [_within_previous(s) for s in steps[-len(found) :]]
    if not steps or all(s.remove for s in steps):
        raise Unreadable(", ".join(repr(w) for w in unknown) or repr(request))
    return Reading(Program(title=describe(steps), steps=steps), unknown)


def _spans_the_inset(fields: dict[str, Any], shape: ShapeName | None) -> bool:
    """Whether a shape set in from the edges by a given margin, with no size or place of its own,
    spans the grid less that margin: "a square one cell in from the edge"."""
    placed = {"width", "height", "at", "region", "relation", "every_corner", "fill"} & fields.keys()
    boxed = shape != "point" and DRAWINGS.get(shape or "", (None, None))[1] is not None
    return boxed and not placed


def _within_previous(step: Step) -> Step:
    """A part taken away ("a square without its centre") is placed in what it is taken from."""
    if step.at is not None or step.relation is not None or step.shape == "cells":
        return step
    return replace(step, relation="inside", of="previous")


# --- parts ---------------------------------------------------------------------------------------

_JOIN = re.compile(
    r"(?:,|;|\.|\band then\b|\bthen\b|\band also\b|\balso\b|\band\b|\bplus\b(?! sign| shape)|\bwith\b)"
)
_STRONG = {";", ".", "then", "and then", "also", "and also"}
_TAKE = re.compile(
    r"(?:\bwithout\b|\bexcept(?: for)?\b|\bminus\b|\bbut not\b|\bexcluding\b|\bleaving out\b|"
    r"\bleave out\b|\bremove\b|\bwith a hole\b|\bbut leave\b|\bbut skip\b|\bskipping\b)"
)


def _parts(text: str) -> list[tuple[str, bool]]:
    """The request cut where a new thing to draw starts, each part with whether it is taken away."""
    cuts = sorted(
        [(m.start(), m.end(), False) for m in _JOIN.finditer(text)]
        + [(m.start(), m.end(), True) for m in _TAKE.finditer(text)]
    )
    parts: list[tuple[str, bool]] = []
    start, remove = 0, False
    for begin, end, takes in cuts:
        if begin < start:
            continue
        before, after = text[start:begin], text[end:]
        if _keeps_together(before, text[begin:end].strip(), after):
            continue
        strong = text[begin:end].strip() in _STRONG and bool(after.strip())
        if takes or ((_names_a_thing(before) or strong) and (strong or _starts_a_thing(after))):
            parts.append((before, remove))
            start, remove = end, takes or (remove and not _names_a_thing(before))
            if takes and before.strip() == "" and parts:
                parts.pop()
    parts.append((text[start:], remove))
    return [(p, r) for p, r in parts if p.strip(" ,.;")]


def _keeps_together(before: str, joint: str, after: str) -> bool:
    """Whether a joining word is inside one thing: the "and" of "between (1, 1) and (5, 1)", or
    the "with" of "join (1, 1) and (1, 6) with a line"."""
    if joint == "and" and re.search(
        r"\b(?:between|join|joining|connect|connecting|link|linking|from) @\d+\s*$", before
    ):
        return True
    return (
        joint == "with"
        and not SHAPE.search(before)
        and bool(re.fullmatch(r"\s*(?:a |an )?(?:straight )?(?:line|segment|row|column)\s*[.!]*\s*", after))
    )


def _names_a_thing(text: str) -> bool:
    return bool(SHAPE.search(text) or re.search(r"@\d|\bletter\b|\bdigit\b|\bnumber\b", text))


_NAMED_LINE = re.compile(
    r"\s*the (?:very )?(?:top|bottom|upper|lower|left|right|middle|centre|first|last|\w+most|\d+th) "
    r"(?:row|column|col)s?\b"
)
"""A row or column named by where it is ("and the left column"): a new thing, not a part of the one
before."""


def _starts_a_thing(text: str) -> bool:
    """Whether the text after a joining word begins a new thing rather than going on describing."""
    head = " ".join(text.split()[:8])
    thing = SHAPE.search(head)
    if thing is None and not re.search(
        rf"\bletter\b|\bdigit\b|^\s*(?:{AGAIN})\b|^\s*(?:a |an |1 )?(?:block|blocks|dot) (?:at|in)\b", head
    ):
        return False
    if (
        thing is not None
        and re.match(r"\s*(?:the |its |of )", head[: thing.start()] + " ")
        and _refers_back(head)
        and not _NAMED_LINE.match(head)
    ):
        return False
    return not (
        thing is not None
        and re.search(r"\b(?:in|on|at|along|into|across|of|to|from) (?:the |a )?$", head[: thing.start()])
    )


def _refers_back(text: str) -> bool:
    return bool(re.search(r"^\s*(?:its|the)\b", text))


class _Part:
    """One part of a request, read rule by rule. Each rule marks the characters it used."""

    def __init__(self, text: str, points: list[Cell], grid: int) -> None:
        self.text, self.points, self.grid = text, points, grid
        self.used = [False] * len(text)
        self.contradicted: list[str] = []
        """Words a rule used but found at odds with the rest ("3 columns at x=1 and x=5")."""

    # -- the rules' tools

    def find(self, pattern: str, group: int = 0) -> re.Match[str] | None:
        """The first match of pattern (as whole words) in what no rule has used yet, marked used."""
        match = self.peek(pattern)
        if match is not None:
            self.mark(match, group)
        return match

    def peek(self, pattern: str) -> re.Match[str] | None:
        """The first match of pattern (as whole words) in what no rule has used yet, not marked."""
        free = "".join("\0" if u else c for c, u in zip(self.text, self.used, strict=True))
        return _compiled(pattern).search(free)

    def find_all(self, pattern: str) -> list[re.Match[str]]:
        found = []
        while (match := self.find(pattern)) is not None:
            found.append(match)
        return found

    def mark(self, match: re.Match[str], group: int = 0) -> None:
        for i in range(match.start(group), match.end(group)):
            self.used[i] = True

    def cell(self, token: str) -> Cell:
        return self.points[int(token[1:])]

    def leftovers(self) -> list[str]:
        """The words no rule used, with each cell written back as (x, y)."""
        words = []
        for match in re.finditer(r"[a-z]+|\d+\w*|@\d+", self.text):
            if not all(self.used[match.start() : match.end()]) and match.group() not in FILLER:
                word = match.group()
                words.append(str(self.cell(word)) if word.startswith("@") else word)
        return words + self.contradicted

    # -- reading

    def read(self, previous: Step | None = None) -> list[Step]:
        fields: dict[str, Any] = {}
        self._keep()
        shape = self._shape(fields)
        if shape is None and previous is not None and self.find(AGAIN):
            shape = previous.shape
            kept = ("width", "height", "hollow", "fill", "char", "direction", "right_angle", "length")
            fields.update(
                {k: getattr(previous, k) for k in kept if getattr(previous, k) != getattr(_BLANK, k)}
            )
        self._modifiers(fields, shape)
        regions = self._regions(fields, shape)
        if fields.pop("_inset", False) and _spans_the_inset(fields, shape):
            fields["fill"] = True
        if fields.pop("_disc", False):
            shape = "disc"
        if fields.pop("_anti", False):
            shape = "anti-diagonal"
        if shape is None and fields.get("relation") == "extend":
            shape = "line"
        if shape is None and "width" in fields and "height" in fields:
            shape = "square" if fields["width"] == fields["height"] else "rectangle"
        if fields.get("relation") == "around" and shape in (None, "circle", "square", "rectangle", "point"):
            shape = "border"
        if shape is None:
            return self._cells_only(fields, regions)
        if "as" in self._extra:  # a line in a named row or column is that row or column
            along, index = self._extra["as"]
            shape, fields["index"] = ("row", "column")[along], index
            fields.pop("direction", None)
        steps = [Step(shape=shape, **fields)]
        if shape in ("row", "column") and "indices" in self._extra:
            steps = [replace(steps[0], index=i) for i in self._extra["indices"]]
        if len(regions) > 1:
            steps = [replace(s, region=r) for s in steps for r in regions]
        return steps

    _extra: dict[str, list[int]]

    def _keep(self) -> None:
        self._extra = {}
        self.find(
            rf"{EXISTING} (?:already )?(?:mark|marks|form|forms|are|is|make|makes|outline|outlines|"
            rf"show|shows|sit|sits|lie|lies|give|gives|start|started)(?: out)?(?: the| a| an)? (?:corners?|"
            rf"start|beginning|outline|ends?|edges?|part|pieces?|half|line|shape)?(?: of (?:it|the "
            rf"\w+|an? \w+))?"
        )
        self.find(
            rf"(?:while |and |but )?(?:keep|keeping|use|using|reuse|reusing|leave|leaving|incorporate|"
            rf"incorporating) (?:all )?{EXISTING}(?: as (?:they are|is))?(?: in place)?"
        )
        self.find(rf"(?:in addition to|besides|as well as) {EXISTING}")

    def _shape(self, fields: dict[str, Any]) -> ShapeName | None:
        if m := self.find(
            r"(?:the )?(?:letter|capital|character|initial|uppercase|lower case|lowercase) ([a-z])(?: shape)?"
        ):
            fields["char"] = m.group(1).upper()
            return "letter"
        if m := self.find(r"(?:the )?(?:digit|number|numeral|figure) (\d)\b"):
            fields["char"] = m.group(1)
            return "letter"
        if m := self.find(r"(?:an? )?([a-wyz]) (?:shape|shaped)"):
            fields["char"] = m.group(1).upper()
            return "letter"
        corners = any_of(
            r"(?:the )?(?:4 |four )?corners? (?:cells?|blocks?)",
            r"(?:the|all|each of the) (?:4 |four )corners",
            r"(?:a |1 )?block in (?:each|every) (?:of the (?:4 )?)?corners?",
        )
        if not self._other_shape() and self.find(corners):
            return "corners"
        if self.find(
            r"(?:fill|filling|cover|covering|colou?r in) (?:in )?(?:the )?(?:cells|gap|space|squares|"
            r"blocks)?(?= between)"
        ):
            return "line"
        if not self._other_shape() and self.find(
            r"fill|filling|cover|covering|colou?r in|(?:a |1 )?solid block(?= (?:of|over|covering|in))"
        ):
            fields["fill"] = True
            self.find(r"everything|all of it|the whole thing|it all")
            return "rectangle"
        if self.find(r"(?:an? |the )?(?<![a-z])x(?! =)(?: shape| pattern)?") and not re.search(
            r"\d by \d", self.text
        ):
            return "x"
        found = None
        for m in SHAPE.finditer(self.text):
            if not any(self.used[m.start() : m.end()]):
                found = m
                break
        if found is None:
            if (self._has_cell() or self._has_region()) and self.find(
                r"(?:1 )?(?:single )?(?:block|dot|point)"
            ):
                return "point"
            return None
        self.mark(found)
        shape = SHAPE_WORDS[found.group(1)]
        if shape in ("diagonal", "anti-diagonal"):
            self.find(r"line|stripe")
        if shape == "corners":
            self.find(r"4(?= \0)")
        if shape == "square" and re.search(r"\d+ by \d+", self.text):
            m2 = re.search(r"(\d+) by (\d+)", self.text)
            assert m2 is not None
            if m2.group(1) != m2.group(2):
                shape = "rectangle"
        return shape

    def _other_shape(self) -> bool:
        return any(not any(self.used[m.start() : m.end()]) for m in SHAPE.finditer(self.text))

    def _free_text(self) -> str:
        return "".join(c if not u else " " for c, u in zip(self.text, self.used, strict=True))

    def _has_cell(self) -> bool:
        return "@" in self._free_text()

    def _has_region(self) -> bool:
        return bool(
            re.search(r"\b(?:cent(?:re|er|red)|middle|top|bottom|left|right|corner)\b", self._free_text())
        )

    def _modifiers(self, fields: dict[str, Any], shape: ShapeName | None) -> None:
        grid = self.grid
        if self.find(
            any_of(
                r"hollow",
                r"outlined?",
                r"empty",
                r"open",
                r"unfilled",
                r"not filled",
                r"just the (?:outline|edges?|border)",
                r"only the (?:outline|edges?|border)",
            )
        ):
            fields["hollow"] = shape not in ("border", "circle")
        if self.find(r"solid|filled(?: in)?|completely filled") and shape == "circle":
            fields["_disc"] = True
        if shape == "square" and self.find(r"(?:of|as a|like a) (?:frame|border|outline)"):
            fields["hollow"] = True
        if self.find(
            r"(?:in |at |into |on )?(?:each|every|all|all 4|the 4|4) (?:of the )?(?:4 )?(?:corners?|"
            r"courners?)(?: of the (?:grid|pad|board))?"
        ):
            fields["every_corner"] = True
        self._turns(fields, shape)
        if shape in ("row", "column"):
            self.find(r"(?:fill|filling|colou?r)(?: in| up)?")  # a row is solid: "fill the top row"
            self._row_group(shape)
        if shape in ("line", "row", "column"):
            self._coordinates(shape)
        self._size(fields, shape)
        self._margin(fields)
        self._place(fields, shape)
        self._line_words(fields, shape)
        self._relation(fields, shape)
        if shape == "line" and (
            m := self.find(r"(?:in|on|along|across|down|up) (?:the )?(row|column) (\d+)")
        ):
            self._extra["as"] = [0 if m.group(1) == "row" else 1, int(m.group(2))]
        if shape in ("row", "column"):
            self._row_column(fields, shape, grid)
        self.find_all(r"tall|wide|long|high|thin|thick|narrow|short|skinny|fat|neat|nice|proper")

    def _size(self, fields: dict[str, Any], shape: ShapeName | None) -> None:
        if m := self.find(rf"(\d+){SIZE_UNIT} (?:by|times) (\d+){SIZE_UNIT}"):
            fields["width"], fields["height"] = int(m.group(1)), int(m.group(2))
        for m in self.find_all(rf"(\d+){SIZE_UNIT} (?:wide|across|in width)|(?:width|wide) (?:of )?(\d+)"):
            fields["width"] = int(m.group(1) or m.group(2))
        for m in self.find_all(rf"(\d+){SIZE_UNIT} (?:tall|high|in height|deep)|height (?:of )?(\d+)"):
            fields["height"] = int(m.group(1) or m.group(2))
        line = shape in ("line", "row", "column", "diagonal", "anti-diagonal")
        if m := self.find(
            rf"(?:size|sides?|side length|length|diameter|of length|long) (?:of )?(\d+)|(\d+){SIZE_UNIT} "
            rf"(?:long|in length|on (?:a|each) side|per side|a side|each side|in size|in diameter)|"
            rf"(?:of|with) (\d+) (?:cells?|blocks?|squares?)(?: on (?:a|each) side)?"
        ):
            n = int(m.group(1) or m.group(2) or m.group(3))
            if line:
                fields["length"] = n
            else:
                fields.setdefault("width", n)
        if m := self.find(
            rf"(\d+) (?:cells?|blocks?)(?= (?:in|as|forming|making|arranged in|to form|to make) "
            rf"(?:a |an |the )?{THING})"
        ):
            fields["length" if line else "width"] = int(m.group(1))
        if line and "length" not in fields and (m := self.find(r"of (\d+)(?! by)")):
            fields["length"] = int(m.group(1))
        if m := self.find(rf"(\d+){SIZE_UNIT}(?! corners)(?= (?:hollow |solid |filled |empty )?{THING})"):
            n = int(m.group(1))
            if line:
                fields["length"] = n
            elif "width" not in fields:
                fields["width"] = n
        if (m := self.find(_FULL)) or (shape is not None and (m := self.find(_TOUCHING))):
            self._full(fields, m.group(0), line)
        if shape == "rectangle" and "width" in fields and "height" in fields:
            w, h = fields["width"], fields["height"]
            if self.find(
                r"(?:standing )?(?:upright|vertical(?:ly)?|on (?:its|one) end|portrait|standing(?: up)?)"
            ):
                fields["width"], fields["height"] = min(w, h), max(w, h)
            elif self.find(r"(?:lying )?(?:flat|horizontal(?:ly)?|on its side|landscape|lying(?: down)?)"):
                fields["width"], fields["height"] = max(w, h), min(w, h)
        if m := self.find(r"small|tiny|little|mini"):
            fields["_small"] = True
        if m := self.find(r"large|big|huge|giant"):
            fields["_large"] = True
        small, large = fields.pop("_small", False), fields.pop("_large", False)
        if (small or large) and shape is not None and "width" not in fields and not fields.get("fill"):
            default = DRAWINGS.get(shape, (None, (5, 5)))[1] or (self.grid, self.grid)
            step = -2 if small else 2
            fields["width"], fields["height"] = (
                min(max(1, default[0] + step), self.grid),
                min(max(1, default[1] + step), self.grid),
            )

    def _full(self, fields: dict[str, Any], said: str, line: bool) -> None:
        """A size that reaches the grid's edges: across it ("as wide as the pad", "from side to
        side"), up it ("full height"), or both ways, less any side the request gave."""
        if line:
            fields["length"] = self.grid
            return
        across = bool(re.search(r"width|wide|side to side|left to right|side edge|left and right", said))
        up = bool(re.search(r"height|tall|high|top to bottom|top and bottom", said))
        if not (across or up):
            across, up = "width" not in fields, "height" not in fields
            if across and up:
                fields["fill"] = True
                return
        if across:
            fields["width"] = self.grid
        if up:
            fields["height"] = self.grid

    def _margin(self, fields: dict[str, Any]) -> None:
        if m := self.find(
            any_of(
                rf"(?:leaving |with |keeping )?(?:a )?(?:gap|margin|space|spacing|border) of (\d+){SIZE_UNIT}"
                rf"(?: (?:from|to) {EDGE}{_OF_GRID})?",
                rf"(\d+){SIZE_UNIT} (?:in |away )?from (?:each |every |all |both )?{EDGE}{_OF_GRID}",
                rf"(?:inset|indented|set in|moved in|brought in)(?: by)? (\d+){SIZE_UNIT}"
                rf"(?: from {EDGE}{_OF_GRID})?",
                rf"(\d+){SIZE_UNIT} (?:inside|inward|inwards)(?: (?:of |from )?{EDGE}{_OF_GRID})?",
                rf"(?:not|without) touching {EDGE}{_OF_GRID}",
            )
        ):
            n = next((g for g in m.groups() if g), None)
            fields["margin"] = int(n or 1)
            fields["_inset"] = n is not None  # not merely "not touching the edges"

    def _place(self, fields: dict[str, Any], shape: ShapeName | None) -> None:
        corner_at = (
            rf"(?:with |whose |so that )?(?:its |the )?({'|'.join(p for p, _ in CORNERS)})(?: corner| cell)?"
            rf"(?: is| sits| lies)? (?:at|on|in) (@\d+)"
        )
        if m := self.find(corner_at):
            fields["corner"] = next(c for p, c in CORNERS if re.fullmatch(p, m.group(1)))
            fields["at"] = self.cell(m.group(2))
        if m := self.find(
            any_of(
                r"(?:centred|cent(?:re|er)d?|middle) (?:on|at|around|in) (@\d+)",
                r"(?:with )?(?:its |the )?(?:centre|center|middle) (?:at|on|in) (@\d+)",
                r"around (@\d+)",
            )
        ):
            fields["at"] = self.cell(m.group(1) or m.group(2) or m.group(3))
            fields["centred_on"] = True
        if m := self.find(
            any_of(
                r"(?:from|between) (@\d+) (?:to|and|till|until|through|thru) (@\d+)",
                r"(?:connecting|connect|joining|join|linking) (@\d+) (?:and|to|with) (@\d+)",
            )
        ):
            a = m.group(1) or m.group(3)
            b = m.group(2) or m.group(4)
            fields["at"], fields["to"] = self.cell(a), self.cell(b)
            if m.group(0).startswith("between"):
                fields["ends"] = False
        if "at" not in fields and (
            m := self.find(
                any_of(
                    r"(?:starting|beginning|begins|starts|start|that starts|which starts)? ?(?:at|"
                    r"from|in|on|with its bottom left (?:corner )?at) (@\d+)",
                    r"(@\d+)",
                )
            )
        ):
            fields["at"] = self.cell(m.group(1) or m.group(2))

    def _regions(self, fields: dict[str, Any], shape: ShapeName | None) -> list[Region]:
        if shape in ("row", "column"):
            return []
        if fields.get("every_corner"):
            return []
        regions: list[Region] = []
        word = "|".join(f"(?:{p})" for p, _ in REGIONS)
        edge = r"(?: (?:corner|corners|edge|side|part|area|half|of the (?:grid|pad|board)))?"
        while m := self.find(rf"(?:(?:in|at|on|along|to|towards|near) )?(?:the )?(?:very )?({word}){edge}"):
            said = m.group(1)
            if shape in ("line", "triangle", "arrow", "right triangle") and self._is_direction(m):
                self._unmark(m)
                break
            region = next(r for p, r in REGIONS if re.fullmatch(p, said))
            if region not in regions:
                regions.append(region)
            nxt = self._and_region(m.end(), word)
            if nxt is None:
                break
        sides = {"left", "right", "top", "bottom"}
        if (
            len(regions) == 2
            and set(regions) <= sides
            and len({r in ("left", "right") for r in regions}) == 2
        ):
            regions = [
                next(
                    r
                    for r in ("top left", "top right", "bottom left", "bottom right")
                    if set(r.split()) == set(regions)
                )
            ]
        if regions:
            fields["region"] = regions[0]
        return regions

    def _and_region(self, end: int, word: str) -> re.Match[str] | None:
        return re.match(rf"\s*(?:and|,|&)\s*(?:the |in the )?(?:{word})", self.text[end:])

    def _is_direction(self, m: re.Match[str]) -> bool:
        before = self.text[max(0, m.start() - 24) : m.start()]
        return bool(
            re.search(
                r"(?:going|heading|running|pointing|points|facing|faces|towards?|goes|runs|extending|"
                r"and)\s*$",
                before,
            )
        ) or (m.group(0).startswith("to the") and "@" in self.text[: m.start()])

    def _unmark(self, m: re.Match[str]) -> None:
        for i in range(m.start(), m.end()):
            self.used[i] = False

    def _line_words(self, fields: dict[str, Any], shape: ShapeName | None) -> None:
        if shape not in (
            "line",
            "triangle",
            "arrow",
            "right triangle",
            "stripes",
            "diagonal",
            "anti-diagonal",
        ):
            return
        if shape == "right triangle":
            if m := self.find(
                r"(?:with )?(?:the |its )?(?:right )?angle(?:d)? (?:corner )?(?:at|in|on) (?:the "
                r")?((?:top|upper|bottom|lower) (?:left|right))(?: corner)?"
            ):
                fields["right_angle"] = next(c for p, c in CORNERS if re.fullmatch(p, m.group(1)))
            return
        verb = (
            r"(?:going|heading|running|pointing|points|point|facing|faces|goes|runs|extending|directed|"
            r"oriented|travelling|traveling|moving)"
        )
        free = shape == "line" and (self._has_cell() or "at" in fields)
        going = rf"(?:{verb} )?(?:towards? )?(?:the )?" if free else rf"{verb} (?:towards? )?(?:the )?"
        if m := self.find(
            going + "(" + "|".join(f"(?:{p})" for p, _ in DIRECTIONS) + r")(?: direction| side| wards)?"
        ):
            said = m.group(1)
            fields["direction"] = next(d for p, d in DIRECTIONS if re.fullmatch(p, said))
        if self.find(r"vertical(?:ly)?|upright|standing"):
            fields.setdefault("direction", "up")
        if self.find(r"horizontal(?:ly)?|flat|lying"):
            fields.setdefault("direction", "right")
        if shape == "triangle" and self.find(
            any_of(
                r"upside down",
                r"inverted",
                r"(?:with )?(?:the |its )?(?:apex|tip|point|top) (?:at the bottom|down|downwards)",
            )
        ):
            fields["direction"] = "down"
        if shape == "triangle" and self.find(
            r"(?:with )?(?:the |its )?(?:apex|tip|point) (?:at the top|up|upwards)|right way up"
        ):
            fields["direction"] = "up"
        if shape == "diagonal" and self.find(
            any_of(
                r"(?:from )?(?:the )?(?:top|upper) left(?: corner)? (?:to|down to|into) (?:the )"
                r"?(?:bottom|lower) right(?: corner)?",
                r"(?:from )?(?:the )?(?:bottom|lower) right(?: corner)? (?:to|up to|into) (?:the "
                r")?(?:top|upper) left(?: corner)?",
                r"(?:starting |going |running )?from (?:the )?(?:top|upper) left(?: corner)?",
                r"(?:from )?(?:the )?(?:bottom|lower) right (?:to|up to) (?:the )?(?:top|upper) left",
                r"descending",
                r"falling",
                r"going down",
            )
        ):
            fields["_anti"] = True
        if shape == "diagonal":
            self.find(
                any_of(
                    r"(?:from )?(?:the )?(?:bottom|lower) left(?: corner)? (?:to|up to|into) (?:the "
                    r")?(?:top|upper) right(?: corner)?",
                    r"(?:from )?(?:the )?(?:top|upper) right(?: corner)? (?:to|down to|into) (?:the "
                    r")?(?:bottom|lower) left(?: corner)?",
                    r"ascending",
                    r"rising",
                    r"going up",
                )
            )

    def _turns(self, fields: dict[str, Any], shape: ShapeName | None) -> None:
        if self.find(
            any_of(
                r"(?:mirrored|mirror(?:ed)? image|flipped|flip|reflected) (?:top to bottom|bottom "
                r"to top|vertically|upside down)",
                r"upside down",
                r"inverted",
            )
        ):
            if shape == "triangle":
                fields["direction"] = "down"
            else:
                fields["mirror"] = "top to bottom"
        if self.find(
            r"(?:(?:a |the )?mirror(?:ed)? image(?: of)?|mirrored|flipped|flip|reflected|reversed|"
            r"backwards)(?: (?:left to right|right to left|horizontally|side to side|sideways|across)"
            r")?"
        ):
            fields["mirror"] = "left to right"
        if m := self.find(
            r"(?:rotated|rotate|turned|turn|spun)(?: by| through)? (\d+)(?: degrees?| deg)?(?: (clockwise|"
            r"anti ?clockwise|counter ?clockwise|to the right|to the left|cw|ccw))?"
        ):
            angle = int(m.group(1)) % 360
            if m.group(2) and (
                "anti" in m.group(2) or "counter" in m.group(2) or m.group(2) in ("ccw", "to the left")
            ):
                angle = (360 - angle) % 360
            if angle in (90, 180, 270):
                fields["rotate"] = angle
        elif self.find(
            r"(?:rotated|turned) (?:a )?quarter(?: turn)?(?: clockwise)?|quarter turn|"
            r"(?:rotated|turned) sideways"
        ):
            fields["rotate"] = 90

    def _relation(self, fields: dict[str, Any], shape: ShapeName | None) -> None:
        ref = (
            rf"({EXISTING}|(?:the |that |this )?(?:{SHAPE.pattern[3:-3]})|it|the grid|the pad|the "
            rf"board|the whole (?:grid|pad|board)|the edge of the (?:grid|pad|board))"
        )
        sides = [
            (
                any_of(
                    r"around",
                    r"surrounding",
                    r"surround",
                    r"surrounds",
                    r"encircling",
                    r"encircle",
                    r"enclosing",
                    r"enclose",
                    r"framing",
                    r"round",
                    r"about",
                ),
                "around",
            ),
            (
                r"(?:directly |immediately |just |right )?(?:to the right of|on the right of|right of|next "
                r"to|beside|alongside|to the side of|adjacent to|touching)",
                "right of",
            ),
            (r"(?:directly |immediately |just )?(?:to the left of|on the left of|left of)", "left of"),
            (r"(?:directly |immediately |just )?(?:above|on top of|over|atop)", "above"),
            (r"(?:directly |immediately |just )?(?:below|under|underneath|beneath)", "below"),
            (r"inside|within|in the middle of|in the centre of|in the center of|inside of", "inside"),
        ]
        for words, relation in sides:
            if m := self.find(rf"(?:{words}) {ref}"):
                fields["relation"] = relation
                fields["of"] = self._reference(m.group(1))
                if relation == "around" and fields["of"] == "grid":
                    fields.pop("relation")
                    fields["fill"] = True
                return
        completes = (
            r"(?:fill in |complete |finish |fill )?the rest of|complete|completing|finish|finishing|"
            r"close|closing|fill in|finish off|close off|make it a full"
        )
        if self.find(
            rf"(?:{completes})(?: off)? (?:the |this |that |it |it into a |it to a |into a )?(?=[a-z]*)"
        ):
            fields["relation"] = "over"
            fields["of"] = "existing"
            self.find(
                any_of(
                    r"(?:that|which) (?:the )?(?:existing )?blocks? (?:started|begun|began|form|"
                    r"make|outline)",
                    r"started",
                    r"begun",
                    r"partial",
                    r"unfinished",
                    r"half (?:done|built)",
                )
            )
        if self.find(r"extend|extending|continue|continuing|lengthen|lengthening|carry on|carry|prolong"):
            fields["relation"] = "extend"
            fields["of"] = "existing"
            self.find(rf"{EXISTING}|(?:the )?(?:existing|current|placed)")
            if m := self.find(
                r"(?:all the way )?(?:to|until|till|up to|down to|out to|across to|towards)"
                r"(?: it (?:hits|reaches))? (?:the |both )?(?:(top|bottom|left|right) ?)?(?:(left|right) ?)?"
                r"(?:edges?|ends?|sides?|borders?|corner)?(?: of the (?:grid|pad|board))?"
            ):
                ways = {"left": "left", "right": "right", "top": "up", "bottom": "down"}
                said = [ways[w] for w in m.groups() if w]
                if said:
                    fields["direction"] = " ".join(said)
            self.find(r"(?:in )?both (?:directions|ways|ends)")
            if "direction" not in fields and (
                m := self.find(r"(up|down|left|right)(?:wards)?|to the (left|right)")
            ):
                fields["direction"] = m.group(1) or m.group(2)

    def _reference(self, said: str) -> Reference:
        if re.fullmatch(EXISTING, said) or said in ("them", "those"):  # "the blocks on the pad" too
            return "existing"
        if re.search(r"grid|pad|board|edge", said):
            return "grid"
        return "previous"

    def _sides(self, shape: ShapeName) -> list[tuple[str, int]]:
        """The words that name a row or column by the side it is on, and its index."""
        last = self.grid - 1
        if shape == "row":
            return [
                (r"top|upper|highest|uppermost|topmost|last", last),
                (r"bottom|lower|lowest|bottommost|first", 0),
            ]
        return [
            (r"left ?most|left|first|western ?most", 0),
            (r"right ?most|right|last|eastern ?most", last),
        ]

    def _row_group(self, shape: ShapeName) -> None:
        """Several rows or columns named together: "the top two rows", "the first 3 columns"."""
        for words, index in self._sides(shape):
            if m := self.find(rf"(?:the )?(?:{words}) (\d+)(?= \0)"):
                n = int(m.group(1))
                self._extra["indices"] = [index - i if index else i for i in range(n)]

    def _coordinates(self, shape: ShapeName) -> None:
        """Rows and columns named by a coordinate: "columns at x=2 and x=7", "a line at y=3" (a
        line so named is that row or column). A count before them that does not match them is
        reported as not understood."""
        first = self.peek(r"([xy]) = \d+")
        if first is None or {"row": "y", "column": "x"}.get(shape, first.group(1)) != first.group(1):
            return
        axis = first.group(1)
        indices = [int(m.group(1)) for m in self.find_all(rf"(?:(?:at|on|along|through) )?{axis} = (\d+)")]
        self._extra["indices"] = indices
        if shape == "line":
            self._extra["as"] = [0 if axis == "y" else 1, indices[0]]
        count = self.find(rf"(\d+)(?= (?:{_LINE_WORDS} )*\0)", 1)
        if count is not None and int(count.group(1)) != len(indices):
            self.contradicted.append(count.group(1))

    def _row_column(self, fields: dict[str, Any], shape: ShapeName, grid: int) -> None:
        row = shape == "row"
        last = grid - 1
        sided = self._sides(shape)
        indices: list[int] = list(self._extra.get("indices", []))
        if m := self.find(
            r"(\d+)th(?: (?:row|column|\0+))? from the (top|bottom|left|right)(?: (?:edge|side))?|(\d+)th"
        ):
            n = int(m.group(1) or m.group(3)) - 1
            side = m.group(2) or ("bottom" if row else "left")
            indices.append(last - n if side in ("top", "right") else n)
        for m in self.find_all(r"(?:number |no |index |#)?(\d+)(?:th)?(?! by)"):
            indices.append(int(m.group(1)))
        if not indices:
            for words, index in sided:
                if self.find(
                    rf"(?:the |on the |at the |along the )?(?:very )?(?:{words})(?: ?most)?(?: (?:edge|"
                    rf"side|end))?"
                ):
                    indices.append(index)
                    break
        if not indices and self.find(r"(?:the )?(?:middle|centre|center|central)"):
            indices.append((grid - 1) // 2)
        self.find(r"(?:on|at|along) (?:the )?(?:edge|side)(?: of the (?:grid|pad|board))?")
        if "at" in fields and not indices and "relation" not in fields:
            x, y = fields["at"]
            indices.append(y if row else x)
        if indices:
            fields["index"] = indices[0]
            self._extra["indices"] = indices

    def _cells_only(self, fields: dict[str, Any], regions: list[Region]) -> list[Step]:
        if "to" in fields:
            ends = bool(fields.get("ends", True))
            return [Step(shape="line", at=fields["at"], to=fields["to"], ends=ends)]
        cells = [self.cell(m.group(0)) for m in self.find_all(r"@\d+")]
        if "at" in fields:
            cells.insert(0, fields["at"])
        if cells:
            return [Step(shape="cells", cells=cells)]
        if regions and self.find(r"(?:1 )?(?:block|dot|point|cell|hole)s?"):
            return [Step(shape="point", region=r) for r in regions]
        if regions and fields.get("relation") is None:
            return [Step(shape="point", region=r) for r in regions]
        return []


@lru_cache(maxsize=1024)
def _compiled(pattern: str) -> re.Pattern[str]:
    return re.compile(rf"(?<![a-z\d@])(?:{pattern})(?![a-z\d])")


def describe(steps: list[Step]) -> str:
    """A short account of a program, in words, for titles and for saying what was understood."""
    parts = []
    for s in steps:
        words = ["without" if s.remove else ""]
        if s.width and s.height:
            words.append(f"{s.width} by {s.height}")
        elif s.width:
            words.append(f"size {s.width}")
        if s.hollow:
            words.append("hollow")
        name = f"{'letter' if s.char.isalpha() else 'digit'} {s.char}" if s.shape == "letter" else s.shape
        if s.shape in ("row", "column") and s.index is not None:
            name = f"{s.shape} {s.index}"
        words.append(name)
        if s.length:
            words.append(f"of {s.length}")
        if s.fill:
            words.append("filling the grid" if not s.region else "filling it")
        if s.direction:
            words.append(f"going {s.direction}" if s.shape == "line" else f"pointing {s.direction}")
        if s.at is not None:
            words.append(
                f"{'centred on' if s.centred_on else 'from' if s.shape == 'line' else 'at'} {list(s.at)}"
            )
        if s.to is not None:
            words.append(f"to {list(s.to)}")
        if s.region:
            words.append(f"in the {s.region}")
        if s.margin:
            words.append(f"{s.margin} in from the edge")
        if s.every_corner:
            words.append("in each corner")
        if s.mirror:
            words.append(f"mirrored {s.mirror}")
        if s.rotate:
            words.append(f"rotated {s.rotate} degrees")
        if s.relation:
            words.append(f"{s.relation} the {s.of if s.of != 'previous' else 'part before'}")
        if s.shape == "cells":
            words.append(", ".join(str(list(c)) for c in s.cells))
        parts.append(" ".join(w for w in words if w))
    return "; ".join(parts)
