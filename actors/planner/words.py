"""The words the offline planner reads, and the cleaning a request gets before it is read:
lower case, misspelt words to the nearest known word, number words to digits, and every cell
written in any common notation to a placeholder (@0, @1, ...). Regular-expression pieces that
several reading rules share are here too."""

from __future__ import annotations

import difflib
import re
from functools import lru_cache

from llmdrone.actors.planner.program import Corner, Direction, Region, ShapeName
from llmdrone.schemas.messages import Cell


def any_of(*alternatives: str) -> str:
    """A regular expression matching any of the alternatives, as one group that captures nothing."""
    return "(?:" + "|".join(alternatives) + ")"


_UNITS = (  # noqa: SIM905 (word lists read best as words)
    "zero one two three four five six seven eight nine ten eleven twelve thirteen fourteen fifteen "
    "sixteen seventeen eighteen nineteen"
).split()
_TENS = {"twenty": 20, "thirty": 30, "forty": 40}
_ORDINALS = (  # noqa: SIM905
    "first second third fourth fifth sixth seventh eighth ninth tenth eleventh twelfth thirteenth "
    "fourteenth fifteenth sixteenth seventeenth eighteenth nineteenth twentieth"
).split()

SHAPE_WORDS: dict[str, ShapeName] = {
    "right angled triangle": "right triangle",
    "right angle triangle": "right triangle",
    "right triangle": "right triangle",
    "filled circle": "disc",
    "solid circle": "disc",
    "full circle": "disc",
    "filled in circle": "disc",
    "disc": "disc",
    "disk": "disc",
    "triangle": "triangle",
    "pyramid": "triangle",
    "circle": "circle",
    "ring": "circle",
    "donut": "circle",
    "doughnut": "circle",
    "loop": "circle",
    "rectangle": "rectangle",
    "oblong": "rectangle",
    "square": "square",
    "box": "square",
    "diamond": "diamond",
    "rhombus": "diamond",
    "plus sign": "plus",
    "plus shape": "plus",
    "plus": "plus",
    "cross": "plus",
    "x shape": "x",
    "saltire": "x",
    "diagonal cross": "x",
    "border": "border",
    "fence": "border",
    "frame": "border",
    "perimeter": "border",
    "edging": "border",
    "checkerboard": "checkerboard",
    "checker board": "checkerboard",
    "chessboard": "checkerboard",
    "chess board": "checkerboard",
    "checkered": "checkerboard",
    "chequered": "checkerboard",
    "checker": "checkerboard",
    "stripes": "stripes",
    "stripe": "stripes",
    "striped": "stripes",
    "corners": "corners",
    "anti diagonal": "anti-diagonal",
    "antidiagonal": "anti-diagonal",
    "other diagonal": "anti-diagonal",
    "diagonal": "diagonal",
    "segment": "line",
    "line": "line",
    "bar": "line",
    "rows": "row",
    "row": "row",
    "columns": "column",
    "column": "column",
    "col": "column",
    "point": "point",
    "dot": "point",
    "heart": "heart",
    "star": "star",
    "smiley face": "smiley",
    "smiley": "smiley",
    "smile": "smiley",
    "happy face": "smiley",
    "arrow": "arrow",
    "staircase": "staircase",
    "stairs": "staircase",
    "steps": "staircase",
    "trapezoid": "trapezoid",
    "trapezium": "trapezoid",
}
FILLER = set(
    """a an the of and to in on at with please pls plz could can you would will i id i'd we
    me us my like want wanted need make build draw place put create give show do lay out set
    some kind sort thanks thank ok okay just also that this is are be it its it's which there
    here for by as into onto from one block blocks cell cells grid pad board using use made up
    nice simple little bit sure hey hi hello let lets let's go get shape shaped pattern design
    figure form drawing formed consisting consist should looks look something stuff really
    now then so all whole entire spot spots position positioned located area region part
    piece pieces each every same way have has having your our their new thing them they those
    these what where there than only more most very much many other another both either u ur
    thx ty cheers thankyou hmm um uh maybe perhaps quick quickly again dont don't not no yes
    go ahead fine good great cool awesome basically like exactly roughly approximately add
    adding""".split()  # noqa: SIM905
)
LEXICON = (
    set(FILLER)
    | {w for phrase in SHAPE_WORDS for w in phrase.split()}
    | set(
        """hollow outline empty open solid filled full fill top bottom upper lower left right
    centre middle centred half corner edge edges side sides border wide tall high long length
    size width height across spanning span spans covering cover whole entire largest biggest
    small large big tiny huge horizontal vertical horizontally vertically diagonally going
    heading running pointing towards toward upwards downwards east west north south up down
    mirrored mirror flipped flip rotated rotate turned turn degrees clockwise anticlockwise
    counterclockwise upside around surround surrounding surrounds encircle enclose next beside
    alongside above below under underneath beneath over inside within between complete finish
    close extend continue lengthen keep keeping existing current placed already without except
    minus excluding remove leaving leave hole gap margin inset away letter capital character
    digit number numeral from starting start begins beginning ending end corner cornered apex
    tip angle angled four each every all edge centered center ones touch touches touching reach
    reaches reaching stretching stretches""".split()  # noqa: SIM905
    )
    | set(_UNITS)
    | set(_TENS)
    | set(_ORDINALS)
)
NAMING = {w for phrase in SHAPE_WORDS for w in phrase.split()} - FILLER | set(
    """x y vertical vertically horizontal horizontally diagonally upright top bottom upper lower
    left right leftmost rightmost topmost bottommost centre center middle central corner corners
    edge edges side sides half north south east west above below under underneath beneath beside
    alongside around inside within between across along upward upwards downward downwards size
    sized wide width tall height high long length big bigger large larger small smaller tiny huge
    giant largest biggest smallest full diameter inset margin gap thick""".split()  # noqa: SIM905
)
"""Words that name a shape, a place or a size: a design that leaves one of them out, or a number,
is not the design that was asked for."""


def names_something(word: str) -> bool:
    """Whether a word the reader did not use is a number, a cell, or one of NAMING."""
    return word[0].isdigit() or word.startswith("(") or word in NAMING


CLOSE_MATCH = 0.8
"""How alike (difflib's ratio) a misspelt word must be to a known word with the same first letter
to be read as it."""


# --- cleaning ------------------------------------------------------------------------------------

_CELL_FORMS = [
    (re.compile(r"[(\[]\s*(\d+)\s*[,;]\s*(\d+)\s*[)\]]"), False),
    (re.compile(r"\bx\s*=?\s*(\d+)\s*,?\s*(?:and\s+)?y\s*=?\s*(\d+)\b"), False),
    (re.compile(r"\by\s*=?\s*(\d+)\s*,?\s*(?:and\s+)?x\s*=?\s*(\d+)\b"), True),
    (re.compile(r"\bcol(?:umn)?\s+(\d+)\s*,?\s*(?:and\s+|in\s+)?row\s+(\d+)\b"), False),
    (re.compile(r"\brow\s+(\d+)\s*,?\s*(?:and\s+|in\s+)?col(?:umn)?\s+(\d+)\b"), True),
    (
        re.compile(
            r"(?:(?<=\bat )|(?<=\bcell )|(?<=\bfrom )|(?<=\bto )|(?<=\band )|(?<=\bon )|(?<=\bbetween "
            r"))(\d+)\s*,\s*(\d+)\b"
        ),
        False,
    ),
]


def cleaned(request: str) -> tuple[str, list[Cell]]:
    """The request in the reader's words, and the cells it names (written @0, @1, ...)."""
    text = request.lower().replace("\u00d7", " x ").replace("centered", "centred")
    text = re.sub(r"[\"'`\u2019]", "", text)
    text = re.sub(r"(\d)\s*x\s*(\d)", r"\1 by \2", text)
    text = re.sub(r"\bwith (?:a|an|1) (\d+ by \d+ )hole\b", r"without a \1square", text)
    text = re.sub(r"\bwith (?:a|an|1) (?:single |small |1 cell |one cell )?hole\b", "without a point", text)
    text = re.sub(r"(?<=[a-z])-(?=[a-z])|_", " ", text)
    text = " ".join(spelt(w) for w in re.findall(r"[a-z]+|\d+|[^\sa-z\d]", text))
    text = _numbers(text)
    text = re.sub(r"\b(\d+) (?:st|nd|rd|th)\b", r"\1th", text)
    text = re.sub(r"\b(\d+)(?:st|nd|rd|th)\b", r"\1th", text)
    text = _FRAMING.sub("a border around ", text)
    points: list[Cell] = []
    for pattern, swapped in _CELL_FORMS:

        def cell(match: re.Match[str], swapped: bool = swapped) -> str:
            a, b = int(match.group(1)), int(match.group(2))
            points.append((b, a) if swapped else (a, b))
            return f" @{len(points) - 1} "

        text = pattern.sub(cell, text)
    text = re.sub(r"\b(?:the )?(?:cell|point|position|spot|location|coordinates?)s?\s+(?=@\d)", "", text)
    return re.sub(r"\s+", " ", text).strip(), points


def _numbers(text: str) -> str:
    for word, value in _TENS.items():
        for unit, digit in zip(_UNITS[1:10], range(1, 10), strict=True):
            text = re.sub(rf"\b{word}[ -]?{unit}\b", str(value + digit), text)
        text = re.sub(rf"\b{word}\b", str(value), text)
    for value, word in sorted(enumerate(_UNITS), key=lambda p: -len(p[1])):
        text = re.sub(rf"\b{word}\b", str(value), text)
    for value, word in enumerate(_ORDINALS, 1):
        text = re.sub(rf"\b{word}\b(?! \d)", f"{value}th", text)  # not "the first 3 rows"
    return text.replace("a single", "1").replace("single", "1")


@lru_cache(maxsize=4096)
def spelt(word: str) -> str:
    """The known word a misspelt one is nearest to, or the word itself (cached)."""
    if not word.isalpha() or len(word) < 4 or word in LEXICON:
        return word
    same_start = [w for w in _WORDS if w[0] == word[0]]
    close = difflib.get_close_matches(word, same_start, n=1, cutoff=CLOSE_MATCH)
    return close[0] if close else word


_WORDS = sorted(LEXICON)


SHAPE = re.compile(r"\b(" + "|".join(sorted(map(re.escape, SHAPE_WORDS), key=len, reverse=True)) + r")\b")


THING = "(?:" + SHAPE.pattern[3:-3] + "|\0+)"
"""A shape's name in a lookahead, whether or not a rule has used it yet."""

AGAIN = (
    r"another(?: one)?|one more|a second(?: one)?|the same(?: one| shape| again| thing)?|again|likewise|same"
)

# --- one part ------------------------------------------------------------------------------------

REGIONS: list[tuple[str, Region]] = [
    (r"(?:top|upper) left|left top|north ?west", "top left"),
    (r"(?:top|upper) right|right top|north ?east", "top right"),
    (r"(?:bottom|lower) left|left bottom|south ?west", "bottom left"),
    (r"(?:bottom|lower) right|right bottom|south ?east", "bottom right"),
    (r"(?:left|western) half", "left half"),
    (r"right half", "right half"),
    (r"(?:top|upper) half", "top half"),
    (r"(?:bottom|lower) half", "bottom half"),
    (r"cent(?:re|er|red|rally)|middle", "centre"),
    (r"top|upper|north", "top"),
    (r"bottom|lower|south", "bottom"),
    (r"left|west", "left"),
    (r"right|east", "right"),
]
DIRECTIONS: list[tuple[str, Direction]] = [
    (
        r"(?:up|upwards) (?:and )?(?:to the )?right|diagonally up (?:to the )?right|north ?east(?:wards?)?",
        "up right",
    ),
    (
        r"(?:up|upwards) (?:and )?(?:to the )?left|diagonally up (?:to the )?left|north ?west(?:wards?)?",
        "up left",
    ),
    (
        any_of(
            r"(?:down|downwards) (?:and )?(?:to the )?right",
            r"diagonally down (?:to the )?right",
            r"south ?east(?:wards?)?",
        ),
        "down right",
    ),
    (
        any_of(
            r"(?:down|downwards) (?:and )?(?:to the )?left",
            r"diagonally down (?:to the )?left",
            r"south ?west(?:wards?)?",
        ),
        "down left",
    ),
    (r"(?:to the )?right(?:wards)?|east(?:wards?)?", "right"),
    (r"(?:to the )?left(?:wards)?|west(?:wards?)?", "left"),
    (r"up(?:wards)?|north(?:wards?)?", "up"),
    (r"down(?:wards)?|south(?:wards?)?", "down"),
]
CORNERS: list[tuple[str, Corner]] = [
    (r"(?:top|upper) left", "top left"),
    (r"(?:top|upper) right", "top right"),
    (r"(?:bottom|lower) left", "bottom left"),
    (r"(?:bottom|lower) right", "bottom right"),
]
SIZE_UNIT = r"(?: ?(?:cells?|blocks?|squares?|units?))?"
EDGE = r"(?:the )?(?:edges?|borders?|sides?|boundary|boundaries|perimeter|outside|rim)"
EXISTING = any_of(
    r"(?:the |those |these )?(?:existing|current|placed|present|old)? ?(?:blocks?|ones|cells)"
    r"(?: (?:already )?(?:there|on the (?:pad|grid|board)|placed))?",
    r"them",
    r"those",
    r"whats? (?:is )?(?:already )?there",
    r"(?:the )?(?:existing|current|placed|old) "
    r"(?:row|column|line|shape|square|rectangle|border|diagonal|group|pattern|design)",
)
"""The blocks already on the pad, as a request names them."""
_FRAMING = re.compile(
    r"(?<!\bthe )(?<!\ba )(?<!\ban )(?<!\bits )\b(?:outline|frame|fence(?: in| off)?|border|ring|box in) "
    rf"(?=(?:the|those|these|them|whats?)\b)(?={EXISTING})"
)
"""A shape's name as the verb for drawing it around the existing blocks: "frame the existing
blocks", "outline them"."""
