"""The flight readers hold numbers as compact float arrays, not as one Python string per cell
(a 30-minute truth.csv read as strings took ~1 GB), and still read every value exactly."""

import numpy as np
import pandas as pd
import pytest

from fgloc.base.atomic import atomic_write_csv
from fgloc.base.errors import FlightFormatError
from fgloc.base.flight.validation import numeric_column, read_table


def test_numeric_columns_are_parsed_once_into_float_arrays(tmp_path):
    rng = np.random.default_rng(4)
    values = rng.standard_normal((500, 3)) * 10.0 ** rng.uniform(-9, 6, (500, 3))
    path = tmp_path / "table.csv"
    atomic_write_csv(path, pd.DataFrame({"t": np.arange(500) * 0.005, "a": values[:, 0], "b": values[:, 1], "std_c": values[:, 2] ** 2,
                                         "ring": ["outer"] * 500, "unused": values[:, 2]}))
    frame = read_table(path, ["t", "a", "b", "ring"], text=("ring",))
    assert list(frame.columns) == ["t", "a", "b", "std_c", "ring"]  # file order, "unused" dropped
    assert all(frame[c].dtype == np.float64 for c in ("t", "a", "b", "std_c"))
    assert not pd.api.types.is_numeric_dtype(frame["ring"].dtype) and frame["ring"].iloc[0] == "outer"
    for k, name in enumerate(("a", "b")):  # written with %.17g: read back bit for bit
        assert np.array_equal(numeric_column(path, frame, name), values[:, k])


@pytest.mark.parametrize("cell", ["abc", "", "1.5.2", "inf"])
def test_a_cell_that_is_no_finite_number_is_still_named(tmp_path, cell):
    path = tmp_path / "table.csv"
    lines = ["t,a"] + [f"{0.1 * k},{k}" for k in range(10)]
    lines[7] = f"0.6,{cell}"
    path.write_text("\n".join(lines) + "\n")
    frame = read_table(path, ["t", "a"])
    with pytest.raises(FlightFormatError) as caught:
        numeric_column(path, frame, "a")
    assert caught.value.row == 7 and caught.value.column == "a" and str(path) in str(caught.value)
