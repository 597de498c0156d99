"""Property fuzzing (hypothesis): loaders, coordinates and the CLI parser never fail
other than as documented."""

import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gradmesh.formats import jsonfile
from gradmesh._text import one_line
from gradmesh.cli.errors import UsageError
from gradmesh.cli.parser import build_parser
from gradmesh.coords import cmv_coordinates, mean_value_coordinates
from gradmesh.mesh import GradientMesh

FUZZ = settings(max_examples=150, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow])

VALID = jsonfile.to_dict(GradientMesh.regular(6, 4, 2, 3, ("R", "G", "B")))

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10 ** 20, 10 ** 20)
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner,
                                                                max_size=5),
    max_leaves=30)


def load_text(tmp_path, text):
    """The only outcomes allowed: a valid mesh or ValueError."""
    p = tmp_path / "m.json"
    p.write_text(text)
    try:
        mesh = jsonfile.read(str(p))
    except ValueError as exc:
        assert str(exc).startswith("cannot load gradient mesh")
        assert len(str(exc)) < 1000
        return None
    mesh.validate()
    return mesh


@FUZZ
@given(doc=json_values)
def test_loader_on_random_json(tmp_path_factory, doc):
    load_text(tmp_path_factory.mktemp("f"), json.dumps(doc))


def _paths(doc, prefix=()):
    """Every (path, value) of a nested document."""
    yield prefix, doc
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _paths(v, prefix + (i,))


PATHS = [p for p, _ in _paths(VALID) if p]


@FUZZ
@given(where=st.sampled_from(PATHS), value=json_values, drop=st.booleans())
def test_loader_on_mutated_mesh(tmp_path_factory, where, value, drop):
    doc = json.loads(json.dumps(VALID))
    parent = doc
    for key in where[:-1]:
        parent = parent[key]
    if drop:
        del parent[where[-1]]
    else:
        parent[where[-1]] = value
    load_text(tmp_path_factory.mktemp("f"), json.dumps(doc))


@FUZZ
@given(data=st.binary(max_size=300), cut=st.integers(0, 2000))
def test_loader_on_corrupted_bytes(tmp_path_factory, data, cut):
    text = json.dumps(VALID).encode()
    p = tmp_path_factory.mktemp("f") / "m.json"
    p.write_bytes(text[:cut] + data + text[cut:])
    try:
        jsonfile.read(str(p))
    except ValueError:
        pass


def test_loader_mutations_can_fail():
    # The harness itself: a mutated document really is rejected (not silently accepted).
    doc = json.loads(json.dumps(VALID))
    doc["faces"][0][0] = 99
    with pytest.raises(ValueError, match="out of range"):
        jsonfile.from_dict(doc)


coord = st.floats(-1e3, 1e3, allow_nan=False)
tiny = st.floats(-1e-9, 1e-9, allow_nan=False)


@st.composite
def near_degenerate(draw):
    """A triangle or quad squashed towards a segment, and points on/near its edges and vertices."""
    n = draw(st.sampled_from([3, 4]))
    a = np.array([draw(coord), draw(coord)])
    d = np.array([draw(st.floats(1e-3, 1e3)), draw(st.floats(-1e3, 1e3))])
    thin = draw(st.floats(1e-9, 1.0))
    normal = np.array([-d[1], d[0]]) * thin
    if n == 3:
        poly = np.array([a, a + d, a + 0.5 * d + normal])
    else:
        poly = np.array([a, a + d, a + d + normal, a + normal])
    pts = []
    for i in range(n):
        p, q = poly[i], poly[(i + 1) % n]
        t = draw(st.floats(0, 1))
        pts.append(p + t * (q - p) + np.array([draw(tiny), draw(tiny)]))
        pts.append(p + np.array([draw(tiny), draw(tiny)]))
    return poly, np.array(pts)


def test_coordinates_finite_on_near_degenerate_polygons():
    outcomes = {"evaluated": 0, "refused": 0}

    @FUZZ
    @given(case=near_degenerate())
    def check(case):
        poly, pts = case
        for func in (mean_value_coordinates, cmv_coordinates):
            try:
                out = func(poly, pts)
            except ValueError:
                # A documented refusal (e.g. a polygon of zero area in floating point).
                outcomes["refused"] += 1
                continue
            outcomes["evaluated"] += 1
            arrays = out if isinstance(out, tuple) else (out,)
            for arr in arrays:
                assert np.isfinite(np.asarray(arr)).all(), (func.__name__, poly.tolist(),
                                                            pts.tolist())

    check()
    # Not vacuous: most cases are evaluated, not refused.
    assert outcomes["evaluated"] >= 0.8 * sum(outcomes.values()), outcomes


# A valid command line per command, and options to append with random values.
BASES = {"demo": ["demo"], "vectorize": ["vectorize", "in.png", "-o", "m.json"],
         "simplify": ["simplify", "m.json", "--image", "in.png", "--thresholds", "1",
                      "--out-dir", "d"],
         "rasterize": ["rasterize", "m.json", "-o", "x.png"]}
OPTIONS = ["--scale", "--width", "--bits", "--cell", "--grid", "--threshold", "--thresholds",
           "--max-memory", "--metric", "--cap", "--preset", "--vertex", "--resolution", "-o"]
VALUES = ["0", "-1", "nan", "inf", "-inf", "1e999", "1e-999", "2x3", "0x0", "1,2", "2,1", "64",
          "65", "16", "512M", "0G", "1e300G", "rms", "fast", "x.png", ""]


@FUZZ
@given(cmd=st.sampled_from(sorted(BASES)),
       extra=st.lists(st.tuples(st.sampled_from(OPTIONS),
                                st.sampled_from(VALUES) | st.text(max_size=6)), max_size=3))
def test_cli_parser_fails_only_with_usage_errors(cmd, extra):
    _check_parse(BASES[cmd] + [tok for pair in extra for tok in pair])


def _check_parse(argv):
    try:
        args = build_parser().parse_args(argv)
    except UsageError as exc:
        assert one_line(exc)
        return
    for name in ("scale", "cell", "threshold", "width", "cap", "resolution", "max_memory"):
        value = getattr(args, name, None)
        if value is not None:
            assert math.isfinite(value) and value >= 0, (name, value)


def test_cli_parser_every_option_with_every_odd_value():
    # Exhaustive over the small lists (hypothesis would rarely pair each option with each value).
    for cmd, base in BASES.items():
        for opt in OPTIONS:
            for value in VALUES:
                _check_parse(base + [opt, value])


@FUZZ
@given(flips=st.lists(st.tuples(st.integers(0, 10 ** 6), st.integers(1, 255)), min_size=1,
                      max_size=4), cut=st.integers(0, 10 ** 6))
def test_gmz_loader_on_corrupted_files(tmp_path_factory, flips, cut):
    from gradmesh.formats import load_mesh, save_mesh

    d = tmp_path_factory.mktemp("g")
    good = jsonfile.from_dict(VALID)
    save_mesh(good, str(d / "m.gmz"))
    data = bytearray((d / "m.gmz").read_bytes())
    for where, xor in flips:
        data[where % len(data)] ^= xor
    (d / "bad.gmz").write_bytes(bytes(data[:max(1, cut % (len(data) + 1))]))
    try:
        load_mesh(str(d / "bad.gmz")).validate()
    except ValueError:
        pass
