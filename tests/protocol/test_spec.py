"""SPEC.md and the protocol code agree: version, header, message types and fields, structs, limits, codes.

The tables of ``protocol/SPEC.md`` are parsed and compared with the registries of
``morphostyle.protocol`` (field names, types, defaults, directions, stream rules), so that neither
can change without the other. Also checks the package's import boundary (DESIGN.md section 6).
"""

from __future__ import annotations

import ast
import importlib.resources
import re
from pathlib import Path

import pytest

from morphostyle.protocol import constants as C
from morphostyle.protocol.codec import HEADER_OPTIONAL, HEADER_REQUIRED
from morphostyle.protocol.errors import CODEC_CODES, ErrorCode, ProtocolError
from morphostyle.protocol.fields import specs_of
from morphostyle.protocol.limits import CEILINGS, DEFAULT_LIMITS
from morphostyle.protocol.messages import MESSAGE_TYPES, STRUCT_TYPES, Message
from morphostyle.protocol.version import PROTOCOL_VERSION

PROTOCOL_DIR = Path(__file__).resolve().parents[2] / "protocol"
SPEC_TEXT = (PROTOCOL_DIR / "SPEC.md").read_text(encoding="utf-8")
DIRECTION_WORDS = {"client → server": "c2s", "server → client": "s2c", "both ways": "both"}


def _cells(line: str) -> list[str]:
    return [c.strip().replace("`", "") for c in line.strip().strip("|").split("|")]


def _parse_spec(text: str) -> dict[tuple[str, str], dict]:
    """Sections keyed by (kind, name): their table rows and, for messages, direction and stream rule."""
    sections: dict[tuple[str, str], dict] = {}
    current: dict | None = None
    in_table = False
    for line in text.splitlines():
        if line.startswith("#"):
            in_table = False
            current = None
            if m := re.match(r"^### `(\w+)`$", line):
                current = sections.setdefault(("message", m.group(1)), {"rows": []})
            elif m := re.match(r"^### Struct `(\w+)`$", line):
                current = sections.setdefault(("struct", m.group(1)), {"rows": []})
            elif m := re.match(r"^## \d+\. (Header|Limits|Error codes)$", line):
                current = sections.setdefault(("section", m.group(1)), {"rows": []})
            continue
        if current is None:
            continue
        if m := re.match(r"^\*(.+); stream id: (\w+)\*$", line):
            current["direction"] = DIRECTION_WORDS[m.group(1)]
            current["stream"] = m.group(2)
        if line.startswith("|") and not current.get("table_done"):
            if not in_table:
                in_table = True  # the header row
                continue
            if re.match(r"^\|[-| ]+\|$", line):
                continue
            current["rows"].append(_cells(line))
        elif in_table:
            in_table = False
            current["table_done"] = True
    return sections


SPEC = _parse_spec(SPEC_TEXT)


def _default_text(required: bool, default: object) -> str:
    if required:
        return "required"
    if default is None:
        return "absent"
    if isinstance(default, bool):
        return "true" if default else "false"
    if isinstance(default, str):
        return f'"{default}"'
    if isinstance(default, tuple):
        return "[" + ", ".join(map(str, default)) + "]"
    return repr(default)


def _code_rows(cls: type) -> list[list[str]]:
    return [[name, s.describe(), _default_text(req, default)] for name, s, req, default in specs_of(cls)[1]]


def test_version_line_matches_code():
    m = re.search(r"^Protocol version: \*\*(\d+\.\d+)\*\*$", SPEC_TEXT, re.M)
    assert m is not None, "SPEC.md lost its version line"
    assert m.group(1) == PROTOCOL_VERSION


def test_spec_is_shipped_as_package_data():
    shipped = importlib.resources.files("morphostyle.protocol") / "SPEC.md"
    assert shipped.read_text(encoding="utf-8") == SPEC_TEXT


def test_every_message_type_is_specified_and_nothing_else():
    in_spec = [name for kind, name in SPEC if kind == "message"]
    assert in_spec == list(MESSAGE_TYPES), "SPEC.md section 5 and MESSAGE_TYPES differ (names or order)"


@pytest.mark.parametrize("mtype", list(MESSAGE_TYPES))
def test_message_fields_match(mtype):
    sec = SPEC[("message", mtype)]
    cls = MESSAGE_TYPES[mtype]
    assert sec.get("direction") == cls.DIRECTION, f"{mtype}: direction"
    assert sec.get("stream") == cls.STREAM, f"{mtype}: stream id rule"
    assert [r[:3] for r in sec["rows"]] == _code_rows(cls), f"{mtype}: field table differs from the code"


@pytest.mark.parametrize("name", list(STRUCT_TYPES))
def test_struct_fields_match(name):
    sec = SPEC.get(("struct", name))
    assert sec is not None, f"SPEC.md has no 'Struct `{name}`' section"
    assert [r[:3] for r in sec["rows"]] == _code_rows(STRUCT_TYPES[name])


def test_no_struct_in_spec_that_code_lacks():
    assert {name for kind, name in SPEC if kind == "struct"} == set(STRUCT_TYPES)


def test_header_table_matches_codec():
    rows = SPEC[("section", "Header")]["rows"]
    names = [r[0] for r in rows]
    assert names == list(HEADER_REQUIRED + HEADER_OPTIONAL)
    defaults = {r[0]: r[2] for r in rows}
    assert all(defaults[k] == "required" for k in HEADER_REQUIRED)
    assert all(defaults[k] == "absent" for k in HEADER_OPTIONAL)
    types = {r[0]: r[1] for r in rows}
    for name, s, _, _ in specs_of(Message)[0]:
        assert types[name] == s.describe(), name


def test_limits_table_matches_code():
    rows = SPEC[("section", "Limits")]["rows"]
    assert [r[0] for r in rows] == list(DEFAULT_LIMITS.as_dict())
    for name, default, ceiling, *_ in rows:
        assert int(default) == getattr(DEFAULT_LIMITS, name), name
        assert int(ceiling) == CEILINGS[name], name


def test_error_code_table_matches_enum():
    rows = SPEC[("section", "Error codes")]["rows"]
    assert [r[0] for r in rows] == [c.value for c in ErrorCode]
    for code, raised_by, *_ in rows:
        expected = "codec" if ErrorCode(code) in CODEC_CODES else "broker" if code == "stream_lost" else "worker"
        assert raised_by == expected, code


def test_canonical_facts_in_spec_match_constants():
    assert ", ".join(C.JOINT_NAMES) in " ".join(SPEC_TEXT.split())
    assert ", ".join(map(str, C.PARENTS)) in SPEC_TEXT.replace("\n  ", " ")
    assert f"**{C.FEATURE_DIM}**" in SPEC_TEXT and f"**{C.CHUNK_FRAMES}-frame**" in SPEC_TEXT


def test_canonical_constants_agree_with_motion_core():
    skeleton = pytest.importorskip("morphostyle.motion.skeleton")
    assert tuple(skeleton.JOINT_NAMES) == C.JOINT_NAMES
    assert tuple(skeleton.PARENTS) == C.PARENTS
    assert skeleton.NUM_JOINTS == C.NUM_JOINTS


LEAF_MODULES = ("morphostyle.errors", "morphostyle.canonical", "morphostyle.paths")


def test_protocol_imports_nothing_of_morphostyle_but_the_leaf_modules():
    for path in sorted(PROTOCOL_DIR.glob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                assert node.level == 0, f"{path.name}: relative import"
                names = [node.module or ""]
            for name in names:
                if name.startswith("morphostyle"):
                    assert name in LEAF_MODULES or name.startswith("morphostyle.protocol"), (
                        f"{path.name} imports {name}"
                    )


def _named_rig_rows() -> dict[str, list[str]]:
    text = SPEC_TEXT.split("### Named rigs", 1)[1].split("\n### ", 1)[0]
    rows = [_cells(line) for line in text.splitlines() if line.startswith("| `")]
    out = {}
    for name, count, joints in rows:
        out[name] = [j.strip() for j in joints.split(",")]
        assert int(count) == len(out[name]), name
    return out


def test_named_rigs_table_matches_the_worker_rig_maps():
    source = pytest.importorskip("morphostyle.runtime.source")
    rigs = pytest.importorskip("morphostyle.motion.rigs")
    table = _named_rig_rows()
    assert list(table) == list(rigs.BUILTIN_RIGS)
    for name, joints in table.items():
        assert tuple(joints) == source.rig_joint_names(name), name


def test_beta_dimension_is_the_canonical_one_everywhere():
    from morphostyle.canonical import BETA_DIM
    from morphostyle.protocol.messages import Target, Welcome

    welcome_rows = {r[0]: r for r in SPEC[("message", "welcome")]["rows"]}
    assert f"`{BETA_DIM}`" in welcome_rows["beta_dim"][3] or f"sends {BETA_DIM}" in welcome_rows["beta_dim"][3]
    assert Welcome.__dataclass_fields__["beta_dim"].default is None  # optional: added in 1.1
    beta_row = next(r for r in SPEC[("struct", "Target")]["rows"] if r[0] == "beta")
    assert f"({BETA_DIM})" in beta_row[3] and "bad_field" in beta_row[3]
    Target(kind="beta", beta=(0.5,) * BETA_DIM)
    with pytest.raises(ProtocolError) as err:
        Target(kind="beta", beta=(0.5,) * (BETA_DIM + 1))
    assert err.value.code is ErrorCode.BAD_FIELD


def test_rest_offsets_are_specified_where_the_worker_sends_them():
    for mtype in ("stream_opened", "frames", "ack"):
        rows = {r[0]: r for r in SPEC[("message", mtype)]["rows"]}
        assert rows["rest_offsets"][1] == f"array <f4 ({C.NUM_JOINTS}, 3)", mtype
    assert "parents" in {r[0] for r in SPEC[("message", "stream_opened")]["rows"]}


def test_changes_section_names_the_current_version():
    changes = SPEC_TEXT.split("## 12. Changes", 1)
    assert len(changes) == 2 and f"### {PROTOCOL_VERSION}" in changes[1]


def test_new_error_codes_are_explained():
    rows = {r[0]: r for r in SPEC[("section", "Error codes")]["rows"]}
    for code in ("hello_required", "hello_repeated", "joint_order"):
        assert code in rows and rows[code][1] == "worker"
