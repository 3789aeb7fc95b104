"""`parse_frame_fast` against the contract: it may only accept what `json.loads` + `OperatorFrame` accept, with the
same seq, t and angles, and it must accept the frames real senders send (or it is no fast path).

Property-based (hypothesis) for the equivalence, example-based for the edge cases worth naming.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from app.operator.angles import N_ANGLES, PLAUSIBLE_RANGES_DEG
from app.wire.messages import SEQ_MAX, OperatorFrame, parse_frame_fast
from tests.hypothesis_profiles import examples

PROPERTY = settings(max_examples=examples(400), deadline=None, suppress_health_check=[HealthCheck.too_slow])
KEYS = ("type", "seq", "t", "angles")
TYPICAL = ('{"type": "frame", "seq": 17, "t": 1765000000.123, '
           '"angles": [0.0, 0.0, 0.0, 10.0, 0.0, 80.0, 5.0, 10.0, 70.0, 0.0, 0.0, 0.0]}')


@dataclass(frozen=True)
class Raw:
    """A JSON fragment written into the text as is: NaN, 1e400, 1E2, an escaped string, ..."""

    text: str


def dump(v: object) -> str:
    """JSON text of `v`; lists element by element so that a `Raw` can sit inside the angles."""
    if isinstance(v, Raw):
        return v.text
    if isinstance(v, list):
        return "[" + ", ".join(dump(x) for x in v) + "]"
    return json.dumps(v)


def dump_pairs(pairs: list[tuple[str, object]]) -> str:
    """A JSON object from (key, value) pairs, in that order, duplicates kept (json.dumps cannot write those)."""
    return "{" + ", ".join(f"{json.dumps(k)}: {dump(v)}" for k, v in pairs) + "}"


def contract(text: str) -> OperatorFrame | None:
    """What `app.api.ws._handle_text` makes of `text` as a frame: the validated frame, or None when it refuses it."""
    try:
        data = json.loads(text)
    except (json.JSONDecodeError, RecursionError):
        return None
    if not isinstance(data, dict) or data.get("type") != "frame":
        return None
    try:
        return OperatorFrame.model_validate(data)
    except ValidationError:
        return None


def same_floats(a: list[float], b: list[float]) -> bool:
    return [repr(x) for x in a] == [repr(x) for x in b]  # -0.0 and 0.0 differ here; == would not see it


def assert_agrees(text: str) -> tuple[int, float | None, list[float]] | None:
    """The property: when the fast path accepts, the contract accepts the same text with the same values."""
    fast = parse_frame_fast(text)
    if fast is None:
        return None  # "not proven": the caller runs the contract, whatever it says is the answer
    frame = contract(text)
    assert frame is not None, f"fast path accepted what the contract refuses: {text!r}"
    seq, t, angles = fast
    assert type(seq) is int and seq == frame.seq
    if t is None:
        assert frame.t is None
    else:
        assert type(t) is float and repr(t) == repr(frame.t)
    assert type(angles) is list and len(angles) == N_ANGLES and all(type(a) is float for a in angles)
    assert same_floats(angles, frame.angles)
    return fast


def check(text: str) -> tuple[int, float | None, list[float]] | None:
    """`assert_agrees` inside a property, counting how often the fast path accepted (--hypothesis-show-statistics)."""
    fast = assert_agrees(text)
    event("fast path: " + ("fell back" if fast is None else "accepted"))
    return fast


# ---- strategies ----

def in_range_angle(lo: float, hi: float) -> st.SearchStrategy:
    return st.one_of(st.floats(lo, hi), st.integers(math.ceil(lo), math.floor(hi)), st.sampled_from([lo, hi]))


valid_angles = st.tuples(*(in_range_angle(lo, hi) for lo, hi in PLAUSIBLE_RANGES_DEG)).map(list)
valid_seq = st.one_of(st.integers(0, 1000), st.integers(0, SEQ_MAX), st.just(SEQ_MAX))
valid_t = st.one_of(st.floats(allow_nan=False, allow_infinity=False), st.floats(0.0, 2e9),
                    st.integers(-2**63, 2**64 - 1), st.integers(-2**80, 2**80))
MISSING = object()


@st.composite
def valid_pairs(draw) -> list[tuple[str, object]]:
    """A valid frame's (key, value) pairs in a random order, with t absent, null or a number."""
    t = draw(st.one_of(st.just(MISSING), st.none(), valid_t))
    pairs = [("type", "frame"), ("seq", draw(valid_seq)), ("angles", draw(valid_angles))]
    if t is not MISSING:
        pairs.append(("t", t))
    return draw(st.permutations(pairs))


# a JSON number written any way the grammar allows (leading '-', fraction, exponent with either case and sign)
json_number = st.from_regex(r"\A-?(0|[1-9][0-9]{0,20})(\.[0-9]{1,25})?([eE][+-]?[0-9]{1,3})?\Z")
odd_literal = st.sampled_from([
    "NaN", "-NaN", "Infinity", "-Infinity", "1e400", "-1e400", "1e309", "4.9e-324", "1" + "0" * 30,
    str(2**63), str(2**64 - 1), str(2**64), str(-2**63), str(-2**63 - 1), "true", "false", "null", '"1.0"',
    '"NaN"', "[1.0]", "{}", "[]", "-0", "-0.0", "0e0", "1E1", "01", "1.", ".5", "+1", "0x10",
])
json_scalar = st.one_of(st.none(), st.booleans(), st.integers(), st.integers(-2**70, 2**70), st.floats(),
                        st.floats(-200.0, 200.0), st.text(max_size=6), st.sampled_from(["frame", "Frame", "hello"]))
json_value = st.recursive(
    json_scalar,
    lambda inner: st.one_of(st.lists(inner, max_size=14),
                            st.dictionaries(st.one_of(st.sampled_from(KEYS), st.text(max_size=4)), inner,
                                            max_size=6)),
    max_leaves=40,
)
wild = st.one_of(json_value, odd_literal.map(Raw), json_number.map(Raw))


def render(pairs: list[tuple[str, object]], style: int) -> str:
    """The text of a frame in one of several spellings a sender might use (all mean the same object)."""
    if style == 0 or any(isinstance(v, Raw) or (isinstance(v, list) and any(isinstance(x, Raw) for x in v))
                         for _, v in pairs) or len({k for k, _ in pairs}) != len(pairs):
        return dump_pairs(pairs)
    d = dict(pairs)
    if style == 1:
        return json.dumps(d, separators=(",", ":"))
    if style == 2:
        return json.dumps(d, indent=2, ensure_ascii=False)
    return "\n " + json.dumps(d) + " \t"


@st.composite
def mutated_frame(draw) -> str:
    """A valid frame with one or two things wrong (or, now and then, still right) in its object or its text."""
    pairs = list(draw(valid_pairs()))
    for _ in range(draw(st.integers(1, 2))):
        keys = [k for k, _ in pairs]
        op = draw(st.sampled_from(["value", "angle", "drop", "extra", "duplicate", "length", "seq", "t", "type",
                                   "nest", "spell"]))
        if op == "value":  # any key's value replaced by anything
            i = draw(st.integers(0, len(pairs) - 1))
            pairs[i] = (pairs[i][0], draw(wild))
        elif op in ("angle", "length", "spell") and "angles" in keys:
            i = keys.index("angles")
            angles = pairs[i][1] if isinstance(pairs[i][1], list) else [0.0] * N_ANGLES
            angles = list(angles)
            if op == "angle":  # one angle: any value, out of range, a literal, a bool, ...
                j = draw(st.integers(0, len(angles) - 1)) if angles else 0
                lo, hi = PLAUSIBLE_RANGES_DEG[j % N_ANGLES]
                value = draw(st.one_of(wild, st.booleans(), st.floats(hi, 1e6, exclude_min=True),
                                       st.floats(-1e6, lo, exclude_max=True), st.just(math.nextafter(hi, math.inf)),
                                       st.just(math.nextafter(lo, -math.inf))))
                angles[j:j + 1] = [value]
            elif op == "length":  # 11 or 13 (or none, or many)
                n = draw(st.sampled_from([0, 1, N_ANGLES - 1, N_ANGLES + 1, 2 * N_ANGLES]))
                angles = (angles * 3)[:n]
            else:  # the same numbers in other JSON spellings: still valid when the value stays in range
                j = draw(st.integers(0, len(angles) - 1)) if angles else 0
                if angles:
                    angles[j] = Raw(draw(json_number))
            pairs[i] = ("angles", angles)
        elif op == "drop":
            del pairs[draw(st.integers(0, len(pairs) - 1))]
            if not pairs:
                pairs = [("type", "frame")]
        elif op == "extra":
            key = draw(st.one_of(st.sampled_from(["x", "Type", "seq ", "T", "angle", ""]), st.text(max_size=4)))
            pairs.insert(draw(st.integers(0, len(pairs))), (key, draw(wild)))
        elif op == "duplicate":  # the raw text repeats a key: json.loads and orjson both keep the last
            key = draw(st.sampled_from(KEYS))
            value = draw(st.one_of(wild, valid_seq, valid_t, valid_angles, st.just("frame")))
            pairs.insert(draw(st.integers(0, len(pairs))), (key, value))
        elif op == "seq":
            value = draw(st.one_of(st.sampled_from([-1, SEQ_MAX + 1, 2**64, 2**64 - 1, 2**100, True, False, 17.0,
                                                    "17", None]), odd_literal.map(Raw), json_number.map(Raw)))
            pairs = [(k, v) for k, v in pairs if k != "seq"] + [("seq", value)]
        elif op == "t":
            value = draw(st.one_of(st.sampled_from([True, False, "1.0", [], {}]), odd_literal.map(Raw),
                                   json_number.map(Raw), st.floats()))
            pairs = [(k, v) for k, v in pairs if k != "t"] + [("t", value)]
        elif op == "type":
            value = draw(st.one_of(st.sampled_from(["Frame", "frame ", "hello", "", None, True, ["frame"]]),
                                   st.sampled_from(['"fr\\u0061me"', '"\\u0066rame"']).map(Raw)))
            pairs = [(k, v) for k, v in pairs if k != "type"] + [("type", value)]
        else:  # nest: the frame inside a list or another object
            inner = Raw(dump_pairs(pairs))
            return draw(st.sampled_from([f"[{inner.text}]", f'{{"frame": {inner.text}}}',
                                         dump_pairs([("type", "frame"), ("seq", 1), ("angles", inner)])]))
    return render(pairs, draw(st.integers(0, 3)))


@st.composite
def edited_text(draw) -> str:
    """A valid frame's text with characters deleted, inserted or replaced (some edits keep it valid: 10.0 -> 100)."""
    text = render(draw(valid_pairs()), draw(st.integers(0, 3)))
    chars = st.sampled_from(list('{}[],:"0123456789.eE-+ tnfalsu\\\ufeff\x00\n\x7f\u00e9\ud800'))
    for _ in range(draw(st.integers(1, 3))):
        i = draw(st.integers(0, len(text)))
        op = draw(st.sampled_from(["delete", "insert", "replace"]))
        if op == "delete":
            text = text[:i] + text[i + 1:]
        elif op == "insert":
            text = text[:i] + draw(chars) + text[i:]
        else:
            text = text[:i] + draw(chars) + text[i + 1:]
    return text


# ---- (a) whenever the fast path accepts, the contract accepts the same frame ----

@PROPERTY
@given(value=json_value)
def test_arbitrary_json_values_accepted_only_when_the_contract_agrees(value):
    check(json.dumps(value))  # allow_nan: NaN/Infinity literals in the text too


@PROPERTY
@given(pairs=st.lists(st.tuples(st.sampled_from(KEYS), wild), max_size=6))
def test_objects_of_frame_keys_with_any_values_accepted_only_when_the_contract_agrees(pairs):
    check(dump_pairs(pairs))


@PROPERTY
@given(text=mutated_frame())
def test_mutated_frames_accepted_only_when_the_contract_agrees(text):
    check(text)


@PROPERTY
@given(text=edited_text())
def test_edited_frame_text_accepted_only_when_the_contract_agrees(text):
    check(text)


@PROPERTY
@given(text=st.text(max_size=60))
def test_arbitrary_text_accepted_only_when_the_contract_agrees(text):
    check(text)


# ---- (b) the frames senders send take the fast path ----

@PROPERTY
@given(pairs=valid_pairs(), style=st.integers(0, 3))
def test_valid_frames_take_the_fast_path(pairs, style):
    text = render(pairs, style)
    assert contract(text) is not None  # the generator makes valid frames
    assert check(text) is not None, f"valid frame not accepted by the fast path: {text!r}"


@PROPERTY
@given(pairs=valid_pairs(), numbers=st.lists(json_number, min_size=N_ANGLES, max_size=N_ANGLES),
       which=st.sets(st.integers(0, N_ANGLES - 1), min_size=1))
def test_any_json_spelling_of_in_range_angles_takes_the_fast_path(pairs, numbers, which):
    pairs = [(k, [Raw(numbers[i]) if i in which else a for i, a in enumerate(v)] if k == "angles" else v)
             for k, v in pairs]
    text = dump_pairs(pairs)
    agreed = check(text)
    if contract(text) is not None:  # the spelled numbers happen to be in range
        assert agreed is not None, f"valid frame not accepted by the fast path: {text!r}"


@PROPERTY
@given(pairs=valid_pairs(), j=st.integers(0, N_ANGLES - 1), data=st.data())
def test_range_edges_decide_like_the_contract(pairs, j, data):
    """Around each bound, to the last bit: the fast path accepts exactly when the contract does."""
    lo, hi = PLAUSIBLE_RANGES_DEG[j]
    edge = data.draw(st.sampled_from([lo, hi]))
    value = data.draw(st.one_of(
        st.sampled_from([edge, math.nextafter(edge, math.inf), math.nextafter(edge, -math.inf), int(edge)]),
        st.floats(edge - 1e-6, edge + 1e-6), st.floats(edge - 1.0, edge + 1.0)))
    pairs = [(k, [value if i == j else a for i, a in enumerate(v)] if k == "angles" else v) for k, v in pairs]
    text = dump_pairs(pairs)
    assert (check(text) is not None) == (contract(text) is not None), text


# ---- (c) named cases ----

def test_the_typical_frame():
    assert assert_agrees(TYPICAL) == (17, 1765000000.123,
                                      [0.0, 0.0, 0.0, 10.0, 0.0, 80.0, 5.0, 10.0, 70.0, 0.0, 0.0, 0.0])


def test_ints_are_floats_as_in_the_contract():
    text = '{"type": "frame", "seq": 3, "t": 12, "angles": [0, 0, 0, 10, 0, 80, 5, 10, 70, 0, 0, -0]}'
    seq, t, angles = assert_agrees(text)
    assert type(t) is float and t == 12.0
    assert all(type(a) is float for a in angles) and angles[5] == 80.0


@pytest.mark.parametrize("pairs", [
    [("type", "frame"), ("seq", 0), ("angles", [0.0] * N_ANGLES)],  # no t
    [("type", "frame"), ("seq", 0), ("t", None), ("angles", [0.0] * N_ANGLES)],  # t null
    [("angles", [0.0] * N_ANGLES), ("seq", SEQ_MAX), ("type", "frame")],  # largest seq, any key order
    [("type", "frame"), ("seq", 1), ("angles", [lo for lo, _ in PLAUSIBLE_RANGES_DEG])],  # bounds are inside
    [("type", "frame"), ("seq", 1), ("angles", [hi for _, hi in PLAUSIBLE_RANGES_DEG])],
    [("type", Raw('"fr\\u0061me"')), ("seq", 1), ("angles", [0.0] * N_ANGLES)],  # an escaped "frame"
    [("type", "frame"), ("seq", True), ("seq", 5), ("angles", [0.0] * N_ANGLES)],  # duplicate: the last counts
])
def test_accepted(pairs):
    assert contract(dump_pairs(pairs)) is not None
    assert assert_agrees(dump_pairs(pairs)) is not None


@pytest.mark.parametrize("text", [
    TYPICAL.replace('"seq": 17', '"seq": true'),  # bool is not an int
    TYPICAL.replace("1765000000.123", "true"),  # nor a float
    TYPICAL.replace("10.0, 0.0, 80.0", "true, 0.0, 80.0"),
    TYPICAL.replace("1765000000.123", "NaN"),  # json.loads reads these literals; the contract refuses them
    TYPICAL.replace("1765000000.123", "Infinity"),
    TYPICAL.replace("80.0", "NaN"),
    TYPICAL.replace("80.0", "1e400"),  # inf after json.loads
    TYPICAL.replace("80.0", "180.00000000000003"),  # just outside
    TYPICAL.replace("80.0", "-90.00000000000001"),
    TYPICAL.replace("80.0", '"80.0"'),
    TYPICAL.replace('"seq": 17', '"seq": -1'),
    TYPICAL.replace('"seq": 17', f'"seq": {SEQ_MAX + 1}'),
    TYPICAL.replace('"seq": 17', f'"seq": {2**64}'),  # orjson reads it as a float
    TYPICAL.replace('"seq": 17', '"seq": 17.0'),
    TYPICAL.replace(", 0.0]}", "]}"),  # 11 angles
    TYPICAL.replace(", 0.0]}", ", 0.0, 0.0]}"),  # 13
    TYPICAL.replace('"type": "frame"', '"type": "hello"'),
    TYPICAL.replace('"seq": 17', '"seq": 17, "extra": 1'),
    TYPICAL.replace('"t": 1765000000.123, ', "").replace('"seq": 17', '"seq": 17, "x": null'),  # 4 keys, no t
    TYPICAL.replace('"seq": 17', '"seq": 5, "seq": true'),  # duplicate: the last counts
    TYPICAL[:-1],  # truncated
    "\ufeff" + TYPICAL,  # a BOM: json.loads refuses it
    f"[{TYPICAL}]",
    "",
    "null",
])
def test_not_taken(text):
    assert parse_frame_fast(text) is None
    assert contract(text) is None


def test_a_frame_without_type_falls_back_to_the_contract():
    """pydantic defaults a missing "type"; the fast path does not prove that case and leaves it to the contract."""
    text = '{"seq": 1, "angles": [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]}'
    assert parse_frame_fast(text) is None
    assert OperatorFrame.model_validate(json.loads(text)).seq == 1


def test_a_seq_beyond_64_bits_is_a_validation_error():
    """Targets echo seq through orjson (64-bit ints only): the contract refuses a larger one before the robot moves."""
    with pytest.raises(ValidationError) as info:
        OperatorFrame.model_validate({"type": "frame", "seq": 2**64, "angles": [0.0] * N_ANGLES})
    assert [e["loc"] for e in info.value.errors()] == [("seq",)]
    with pytest.raises(ValidationError):
        OperatorFrame.model_validate({"type": "frame", "seq": SEQ_MAX + 1, "angles": [0.0] * N_ANGLES})
    assert OperatorFrame.model_validate({"type": "frame", "seq": SEQ_MAX, "angles": [0.0] * N_ANGLES}).seq == SEQ_MAX
