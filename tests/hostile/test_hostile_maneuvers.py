"""Hostile manoeuvre tables: each is refused before anything runs, with one line naming the
file, the field, the value and what is allowed, exit status 2, and no run directory."""

from __future__ import annotations

import pytest
from hostile_helpers import assert_refused, run_cli, write

BASE = '''name = "m"
plant = "sumo"
duration_s = 30.0
step_s = 0.1
[platoon]
size = 4
[controller]
protocol = "{protocol}"
[sumo]
scenario = "highway"
[[joiners]]
id = "joiner"
lane = 2
offset_m = -80.0
'''

JOIN = '[[maneuvers]]\nid = "{id}"\nkind = "join"\nvehicle = "joiner"\n{more}\n'
LEAVE = '[[maneuvers]]\nid = "{id}"\nkind = "leave"\nvehicle = "{who}"\n{more}\n'


def text(*tables: str, protocol: str = "compositional", plant: str = "sumo") -> str:
    return BASE.format(protocol=protocol).replace('plant = "sumo"', f'plant = "{plant}"') \
        + "".join(tables)


REFUSED = [
    # (id, experiment text, field named, words of the message)
    ("join-position-beyond-platoon",
     text(JOIN.format(id="j", more="position = 7")), "maneuvers[0].position",
     ["7", "beyond the platoon", "1..4"]),
    ("join-position-zero", text(JOIN.format(id="j", more="position = 0")),
     "maneuvers[0].position", ["beyond the platoon"]),
    ("join-position-word", text(JOIN.format(id="j", more='position = "middle"')),
     "maneuvers[0].position", ["'middle'", "'back', 'front'"]),
    ("leave-before-its-join",
     text(JOIN.format(id="j", more="start_s = 10.0"),
          LEAVE.format(id="l", who="joiner", more="start_s = 5.0")),
     "maneuvers[1].start_s", ["5.0", "'joiner'", "only once 'j'", "after = 'j'"]),
    ("leave-of-a-joiner-not-yet-joined",
     text(LEAVE.format(id="l", who="joiner", more=""),
          JOIN.format(id="j", more="start_s = 10.0")),
     "maneuvers[0].vehicle", ["'joiner'", "in no platoon yet", "only after a join"]),
    ("merge-before-its-split",
     text('[[maneuvers]]\nid = "s"\nkind = "split"\nposition = 2\nstart_s = 10.0\n'
          '[[maneuvers]]\nid = "m"\nkind = "merge"\nplatoon = 1\nstart_s = 4.0\n'),
     "maneuvers[1].start_s", ["platoon 1 exists only once 's'"]),
    ("merge-of-no-platoon",
     text('[[maneuvers]]\nid = "m"\nkind = "merge"\nplatoon = 1\n'),
     "maneuvers[0].platoon", ["no platoon 1"]),
    ("two-on-one-member-at-once",
     text(JOIN.format(id="j", more="position = 2\nstart_s = 2.0"),
          LEAVE.format(id="l", who="platoon.1", more="start_s = 3.0")),
     "maneuvers[1].start_s", ["'platoon.1'", "'j' and 'l' at once"]),
    ("leave-of-the-leader", text(LEAVE.format(id="l", who="platoon.0", more="")),
     "maneuvers[0].vehicle", ["leads platoon 0"]),
    ("join-of-an-unknown-vehicle",
     text('[[maneuvers]]\nkind = "join"\nvehicle = "nobody"\n'),
     "maneuvers[0].vehicle", ["'nobody'", "[[joiners]]"]),
    ("split-at-the-leader",
     text('[[maneuvers]]\nkind = "split"\nposition = 0\n'), "maneuvers[0].position",
     ["1..3"]),
    ("after-unknown", text(JOIN.format(id="j", more='after = "x"')), "maneuvers[0].after",
     ["'x'", "earlier manoeuvre"]),
    ("duplicate-id", text(JOIN.format(id="a", more=""), LEAVE.format(id="a", who="platoon.2",
                                                                     more="start_s = 29.0")),
     "maneuvers[1].id", ["'a'", "unique"]),
    ("cc-law", text(JOIN.format(id="j", more=""), protocol="cc-path-cacc")
     .replace("[controller]", "[actuation]\nlag_model = \"plexe\"\n[controller]"),
     "controller.protocol", ["'cc-path-cacc'", "'path-cacc'"]),
    ("ideal-plant", text(JOIN.format(id="j", more=""), plant="ideal"), "maneuvers",
     ["plant = 'sumo'"]),
    ("vehicle-id-of-a-member", text().replace('id = "joiner"', 'id = "platoon.1"'),
     "joiners[0].id", ["'platoon.1'"]),
    ("rate-zero", text(JOIN.format(id="j", more="gap_rate_mps = 0.0")),
     "maneuvers[0].gap_rate_mps", ["> 0"]),
    ("start-after-the-run", text(JOIN.format(id="j", more="start_s = 31.0")),
     "maneuvers[0].start_s", ["duration_s = 30.0"]),
    ("unknown-key", text(JOIN.format(id="j", more="positon = 2")), "maneuvers[0].positon",
     ["did you mean 'position'"]),
    ("vehicle-classes", text(JOIN.format(id="j", more="")).replace(
        "size = 4\n", 'size = 4\nvehicle_class = "car"\n'), "platoon.vehicle_class",
     ["manoeuvres change"]),
]


@pytest.mark.parametrize("case", REFUSED, ids=[c[0] for c in REFUSED])
def test_refused_with_one_line(case, tmp_path, capsys):
    _, body, field, words = case
    path = write(tmp_path / "exp.toml", body)
    out = tmp_path / "out"
    code, _, err = run_cli(["run", path, "--out", out], capsys)
    line = assert_refused(code, err, str(path), field, *words)
    assert not out.exists(), line


def test_a_second_manoeuvre_after_the_first_is_accepted(tmp_path):
    """The refusal of two manoeuvres on one member is about overlap: ``after`` orders them."""
    from platoon.config import load_experiment

    path = write(tmp_path / "exp.toml", text(
        JOIN.format(id="j", more="position = 2\nstart_s = 2.0"),
        LEAVE.format(id="l", who="platoon.1", more='after = "j"')))
    exp = load_experiment(path)
    assert [m.id for m in exp.maneuvers] == ["j", "l"]
