"""The offline planner's design language: requests read into programs (parse.py), programs drawn
into cells (draw.py), and what it says about words it did not understand."""

from pathlib import Path

import msgspec
import pytest

from llmdrone.actors.planner import shapes
from llmdrone.actors.planner.backends import OfflineBackend, PlanningError, make_backend
from llmdrone.actors.planner.config import PlannerConfig
from llmdrone.actors.planner.draw import ProgramError, compile_program
from llmdrone.actors.planner.offline import NotUnderstood, design_for
from llmdrone.actors.planner.parse import read_request
from llmdrone.actors.planner.planning import Planner
from llmdrone.actors.planner.program import Program, Step
from llmdrone.actors.planner.prompt import PlanningContext
from llmdrone.evaluate import load_suite

SUITES = Path(__file__).parent.parent / "bench" / "suites"


def picture(rows: str) -> set[tuple[int, int]]:
    """Cells from rows of '#' and '.', top row first."""
    lines = rows.split()
    return {(x, len(lines) - 1 - y) for y, line in enumerate(lines) for x, c in enumerate(line) if c == "#"}


def drawn(grid: int, *steps: Step, existing: tuple[tuple[int, int], ...] = ()) -> set[tuple[int, int]]:
    return compile_program(Program(steps=list(steps)), grid, existing)


# --- drawing programs ----------------------------------------------------------------------------


def test_a_shape_repeated_in_each_corner_keeps_its_margin():
    cells = drawn(7, Step(shape="square", width=2, every_corner=True, margin=1))
    assert cells == picture(
        """
        .......
        .##.##.
        .##.##.
        .......
        .##.##.
        .##.##.
        .......
        """
    )


def test_a_margin_sets_a_grid_wide_shape_in_from_every_edge():
    assert drawn(5, Step(shape="border", margin=1)) == picture(
        """
        .....
        .###.
        .#.#.
        .###.
        .....
        """
    )


def test_turning_and_mirroring_happen_inside_the_box():
    tall = drawn(6, Step(shape="rectangle", width=3, height=1, rotate=90, at=(0, 0)))
    assert tall == {(0, 0), (0, 1), (0, 2)}
    right = drawn(5, Step(shape="triangle", direction="right", region="bottom left"))
    assert right == picture(
        """
        #....
        ##...
        ###..
        ##...
        #....
        """
    )
    corner = drawn(3, Step(shape="right triangle", width=3, right_angle="top right"))
    assert corner == picture(
        """
        ###
        .##
        ..#
        """
    )


def test_a_line_runs_from_its_start_the_way_it_points():
    assert drawn(8, Step(shape="line", at=(2, 3), direction="up right", length=3)) == {(2, 3), (3, 4), (4, 5)}
    assert drawn(8, Step(shape="line", at=(1, 1), to=(1, 4))) == {(1, 1), (1, 2), (1, 3), (1, 4)}
    assert drawn(8, Step(shape="line", at=(1, 1), to=(5, 1), ends=False)) == {(2, 1), (3, 1), (4, 1)}
    with pytest.raises(ProgramError, match="not a straight row, column or diagonal"):
        drawn(8, Step(shape="line", at=(0, 0), to=(3, 1)))


def test_relations_place_a_box_against_the_existing_blocks():
    existing = ((3, 3), (4, 3))
    assert drawn(8, Step(shape="square", width=2, relation="above"), existing=existing) == {
        (3, 4),
        (4, 4),
        (3, 5),
        (4, 5),
    }
    assert drawn(8, Step(shape="point", relation="right of"), existing=existing) == {(5, 3)}
    ring = drawn(8, Step(shape="border", relation="around"), existing=existing)
    assert ring == {(x + 2, y + 2) for x, y in shapes.border(4, 3)}
    assert drawn(8, Step(shape="line", relation="extend", direction="left"), existing=existing) == {
        (x, 3) for x in range(5)
    }
    assert drawn(5, Step(shape="border", relation="over"), existing=((1, 1), (3, 3))) == {
        (x + 1, y + 1) for x, y in shapes.border(3, 3)
    }


def test_steps_add_and_take_away_in_order():
    cells = drawn(
        5,
        Step(shape="square", width=3),
        Step(shape="point", remove=True, relation="inside", of="previous"),
    )
    assert cells == {(x, y) for x in (1, 2, 3) for y in (1, 2, 3)} - {(2, 2)}


@pytest.mark.parametrize(
    ("step", "error"),
    [
        (Step(shape="square", width=6), "does not fit on a 5x5 grid"),
        (Step(shape="square", relation="above"), "no blocks on the pad"),
        (Step(shape="letter", char="?"), "no glyph"),
        (Step(shape="border", margin=3), "leaves no room"),
        (Step(shape="line", at=(3, 3), length=4), "off the 5x5 grid"),
    ],
)
def test_a_program_that_cannot_be_drawn_says_which_step_and_why(step, error):
    with pytest.raises(ProgramError, match=rf"step 1 \({step.shape}\): .*{error}"):
        drawn(5, step)


def test_a_program_round_trips_through_json():
    program = Program(title="t", steps=[Step(shape="line", at=(1, 2), direction="up", length=3)])
    encoded = msgspec.json.encode(program)
    assert msgspec.json.decode(encoded, type=Program) == program
    assert b"remove" not in encoded  # defaults are left out


# --- reading requests ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("request_text", "grid", "existing", "cells"),
    [
        ("the rightmost column", 4, (), {(3, y) for y in range(4)}),
        ("the column on the left edge", 4, (), {(0, y) for y in range(4)}),
        ("the middle row", 5, (), {(x, 2) for x in range(5)}),
        ("a square spanning the whole grid", 3, (), shapes.rectangle(3, 3)),
        ("a line of 4 starting at (2, 3) going up", 8, (), {(2, y) for y in range(3, 7)}),
        ("a border set in one cell from the edge", 5, (), {(x + 1, y + 1) for x, y in shapes.border(3, 3)}),
        ("a 2 by 2 square in each corner", 5, (), picture("##.## ##.## ..... ##.## ##.##")),
        ("a block at row 1 column 3", 5, (), {(3, 1)}),
        ("a block at column 3, row 1", 5, (), {(3, 1)}),
        ("a block at x=3 y=1", 5, (), {(3, 1)}),
        (
            "could u pls make a sqaure 3x3 in the top rigth corner thx",
            5,
            (),
            picture("..### ..### ..### ..... ....."),
        ),
        ("a five by five square without its centre", 5, (), shapes.rectangle(5, 5) - {(2, 2)}),
        ("extend the row to the right edge", 6, ((1, 2), (2, 2)), {(x, 2) for x in range(1, 6)}),
        ("a fence around them", 6, ((2, 2), (3, 3)), {(x + 1, y + 1) for x, y in shapes.border(4, 4)}),
        ("a 3 by 3 square, and a cross in the bottom left", 9, (), None),
        ("two full-height columns at x=2 and at x=7", 10, (), {(x, y) for x in (2, 7) for y in range(10)}),
        ("a horizontal line at y=3", 6, (), {(x, 3) for x in range(6)}),
        ("a square one cell in from the edge", 6, (), {(x + 1, y + 1) for x, y in shapes.rectangle(4, 4)}),
        ("a square not touching the edges", 7, (), {(x + 2, y + 2) for x, y in shapes.rectangle(3, 3)}),
        ("a border touching the edges", 5, (), shapes.border(5, 5)),
        ("a rectangle as wide as the pad and 2 tall", 6, (), {(x, y) for x in range(6) for y in (2, 3)}),
        ("frame the existing blocks", 6, ((2, 2), (3, 2)), {(x + 1, y + 1) for x, y in shapes.border(4, 3)}),
        (
            "a frame around the blocks already on the pad",
            6,
            ((2, 2),),
            {(x + 1, y + 1) for x, y in shapes.border(3, 3)},
        ),
        ("fill the entire bottom row", 5, (), {(x, 0) for x in range(5)}),
        (
            "fill the top row and the left column",
            4,
            (),
            {(x, 3) for x in range(4)} | {(0, y) for y in range(4)},
        ),
    ],
)
def test_plain_rewordings_are_read(request_text, grid, existing, cells):
    design = design_for(request_text, grid, existing)
    assert design.unknown == []
    if cells is not None:
        assert design.cells - set(existing) == cells - set(existing)


def test_words_it_cannot_read_are_named_with_what_it_read():
    design = design_for("a 3 by 3 square in the top right, in glittery purple", 6)
    assert design.cells == {(x, y) for x in (3, 4, 5) for y in (3, 4, 5)}
    assert design.unknown == ["glittery", "purple"]
    draft = Planner(OfflineBackend()).plan(PlanningContext("a heart made of glittery blocks", 8))
    assert "did not understand 'glittery'" in draft.reasoning and "heart" in draft.reasoning


@pytest.mark.parametrize(
    ("request_text", "unread"),
    [
        ("a 2 by 2 square at x=3", ["x", "3"]),  # a column's coordinate, no column
        ("3 columns at x=1 and x=5", ["3"]),  # a count at odds with the columns named
        ("a 2 by 2 square at (1, 1) near (4, 4)", ["(4, 4)"]),
    ],
)
def test_a_request_read_in_part_is_refused_naming_the_words(request_text, unread):
    assert design_for(request_text, 8).unread == unread
    with pytest.raises(PlanningError) as refused:
        Planner(OfflineBackend()).plan(PlanningContext(request_text, 8))
    named = ", ".join(repr(w) for w in unread)
    assert f"did not understand {named} in {request_text!r}, so it builds nothing" in str(refused.value)
    assert "--best-effort" in str(refused.value)


def test_best_effort_builds_the_partial_reading_and_says_so():
    context = PlanningContext("a 2 by 2 square at x=3", 6)
    for backend in (
        OfflineBackend(best_effort=True),
        make_backend("offline", PlannerConfig(best_effort=True)),
    ):
        draft = Planner(backend).plan(context)
        assert set(draft.new_cells) == {(2, 2), (3, 2), (2, 3), (3, 3)}
        assert draft.reasoning.startswith("best effort, a partial reading: drew 2 by 2 square")
        assert draft.reasoning.endswith("did not understand 'x', '3'")


def test_a_request_with_nothing_to_draw_names_its_words():
    with pytest.raises(NotUnderstood, match=r"found nothing to draw in 'portrait', 'cat'"):
        design_for("a portrait of my cat", 10)
    with pytest.raises(PlanningError, match=r"'portrait', 'cat'"):
        Planner(OfflineBackend()).plan(PlanningContext("a portrait of my cat", 10))


def test_reading_is_deterministic():
    text = "a hollow diamond in the top left, then the letter T mirrored, without (0, 0)"
    assert read_request(text, 12) == read_request(text, 12)


@pytest.mark.parametrize("suite", ["language-dev.jsonl", "language-test.jsonl"])
def test_every_case_is_understood_or_names_what_it_did_not_understand(suite):
    for case in load_suite(SUITES / suite):
        try:
            design = design_for(case.request, case.grid, case.existing)
        except NotUnderstood as exc:
            assert "'" in str(exc), f"{case.id}: {exc}"
            continue
        context = PlanningContext(case.request, case.grid, occupied=tuple(case.existing))
        if design.unread:
            with pytest.raises(PlanningError) as refused:
                Planner(OfflineBackend()).plan(context)
            assert all(repr(w) in str(refused.value) for w in design.unread), case.id
        elif design.unknown:
            draft = Planner(OfflineBackend()).plan(context)
            assert all(repr(w) in draft.reasoning for w in design.unknown), case.id
