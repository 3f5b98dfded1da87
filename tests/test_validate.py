import pytest

from llmdrone.actors.planner.validate import FAILURES, read_answer

GOOD = {"title": "t", "new_cells": [[0, 0], [1, 0]], "existing_cells_used": [], "reasoning": "r"}


def kinds(answer, occupied=(), strict=False) -> list[str]:
    return [p.kind for p in read_answer(answer, 3, occupied, strict=strict).problems]


@pytest.mark.parametrize(
    ("answer", "kind"),
    [
        ("I would build a nice square.", "unparseable"),
        ("{'title': 'single quotes'}", "unparseable"),
        ({"title": "t", "cells": [[0, 0]]}, "schema_mismatch"),
        ({**GOOD, "new_cells": "0,0"}, "schema_mismatch"),
        ({**GOOD, "new_cells": [[0, 0, 1]]}, "schema_mismatch"),
        ({**GOOD, "new_cells": [[0.5, 1]]}, "non_integer"),
        ({**GOOD, "new_cells": [["1", "2"]]}, "non_integer"),
        ({**GOOD, "new_cells": [[0, 3]]}, "out_of_bounds"),
        ({**GOOD, "new_cells": [[-1, 0]]}, "out_of_bounds"),
        ({**GOOD, "new_cells": [[0, 0], [0, 0]]}, "duplicate"),
        ({**GOOD, "new_cells": []}, "empty_plan"),
    ],
)
def test_every_failure_is_named_by_kind(answer, kind):
    assert kinds(answer) == [kind]
    assert kind in FAILURES


def test_a_good_answer_passes_as_text_or_tool_input():
    import json

    for answer in (GOOD, json.dumps(GOOD), f"Here you go:\n```json\n{json.dumps(GOOD)}\n```"):
        checked = read_answer(answer, 3, [])
        assert checked.ok and checked.draft.new_cells == [(0, 0), (1, 0)]
        assert checked.repairs == []


def test_other_json_in_prose_does_not_hide_the_plan():
    import json

    checked = read_answer(f"Start at [0, 0], then: {json.dumps(GOOD)}", 3, [])
    assert checked.ok and checked.draft.new_cells == [(0, 0), (1, 0)]


def test_occupied_new_cells_are_dropped_or_refused_when_strict():
    checked = read_answer(GOOD, 3, [(0, 0)])
    assert checked.ok and checked.draft.new_cells == [(1, 0)] and checked.repairs == ["dropped_occupied"]
    assert kinds(GOOD, [(0, 0)], strict=True) == ["overlaps_existing"]


def test_existing_cells_that_hold_no_block_are_not_kept():
    checked = read_answer({**GOOD, "existing_cells_used": [[2, 2]]}, 3, [])
    assert checked.draft.existing_cells_used == []


def test_a_list_of_partial_designs_is_merged_in_order():
    parts = [{**GOOD, "new_cells": [[2, 2]]}, {**GOOD, "new_cells": [[0, 1]], "reasoning": "more"}]
    checked = read_answer(parts, 3, [])
    assert checked.ok and checked.draft.new_cells == [(2, 2), (0, 1)]
    assert checked.repairs == ["merged_split"] and checked.draft.reasoning == "r more"


def test_several_problems_are_all_reported():
    assert set(kinds({**GOOD, "new_cells": [[5, 5], [1, 1], [1, 1]]})) == {"out_of_bounds", "duplicate"}


def test_blocked_cells_take_no_block():
    answer = {"title": "t", "new_cells": [[0, 0], [1, 0]], "existing_cells_used": [], "reasoning": ""}
    checked = read_answer(answer, 4, [], blocked=[(1, 0)])
    assert checked.ok and checked.draft.new_cells == [(0, 0)] and checked.repairs == ["dropped_blocked"]
    strict = read_answer(answer, 4, [], blocked=[(1, 0)], strict=True)
    assert [p.kind for p in strict.problems] == ["blocked"]
