"""benchmarks.scale: its table of costs by fleet size, and its refusals (the figures themselves are benchmarks)."""
import json

import pytest

from benchmarks import scale


def test_the_scale_table_has_a_row_per_fleet_with_every_cost(capsys):
    assert scale.main(["--layout", "classic", "--robots", "2", "6", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert [r["robots"] for r in result["rows"]] == [2, 6] and len(result["load_average"]) == 2
    for row in result["rows"]:
        assert all(row[key] > 0 for key in scale.COSTS + ("render_ms",))
    growth = result["growth"]
    assert (growth["from"], growth["to"]) == (2, 6)  # no 16-robot row: from the smallest fleet
    assert growth["view_us"] == pytest.approx(result["rows"][1]["view_us"] / result["rows"][0]["view_us"])


@pytest.mark.parametrize("argv, message", [
    (["--layout", "classic", "--robots", "81"], "argument --robots: layout 'classic': 81 robots do not fit"),
    (["--layout", "moon"], "argument --layout: unknown layout"),
    (["--robots", "0"], "argument --robots: must be from 1 to 1,000, got 0"),
])
def test_a_bad_flag_is_refused_naming_it(argv, message, capsys):
    with pytest.raises(SystemExit) as exit:
        scale.main(argv)
    assert exit.value.code == 2 and message in capsys.readouterr().err
