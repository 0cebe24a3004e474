"""docs/CONFIG.md and the config agree: every key of `cellctl config default` and of the
schema has its row, every row names a real key, and the defaults shown are the real ones."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

from controller.config import _MISSING, SCHEMA, Field, Table, default_config_text

DOC = Path(__file__).resolve().parents[1] / "docs" / "CONFIG.md"
# tables of named entries and the placeholder the page writes for the name
PLACEHOLDERS = {"cameras": "NAME", "dp.products": "N", "dp.products.N.cameras": "NAME",
                "hmi.users": "NAME", "opcua.users": "NAME"}


def _schema_keys(schema=SCHEMA, prefix="") -> dict[str, Field]:
    out = {}
    for k, v in schema.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, Field):
            out[key] = v
        elif isinstance(v, Table):
            out.update(_schema_keys(v.fields, f"{key}.{PLACEHOLDERS[key]}"))
        else:
            out.update(_schema_keys(v, key))
    return out


def _file_keys(d: dict, prefix="") -> dict:
    out = {}
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else k
        if prefix in PLACEHOLDERS:               # a named entry: write its placeholder
            key = f"{prefix}.{PLACEHOLDERS[prefix]}"
        if isinstance(v, dict):
            out.update(_file_keys(v, key))
        else:
            out.setdefault(key, v)
    return out


def _doc_rows() -> dict[str, str]:
    rows = {}
    for line in DOC.read_text("utf-8").splitlines():
        m = re.match(r"^\| `([\w.]+)` \| ([^|]*) \|", line)
        if m:
            assert m.group(1) not in rows, f"{m.group(1)} documented twice"
            rows[m.group(1)] = m.group(2).strip()
    return rows


def _doc_value(cell: str):
    m = re.match(r"^`(.+?)`", cell)
    return None if m is None else tomllib.loads(f"v = {m.group(1)}")["v"]


def test_every_key_of_the_default_config_and_of_the_schema_has_a_row_and_no_other_row():
    rows = _doc_rows()
    file_keys = set(_file_keys(tomllib.loads(default_config_text())))
    schema_keys = set(_schema_keys())
    assert file_keys <= schema_keys                      # the default file is valid
    assert sorted(file_keys - set(rows)) == []
    assert sorted(schema_keys - set(rows)) == []
    assert sorted(set(rows) - schema_keys) == []


def test_the_defaults_on_the_page_are_the_values_of_the_default_file_or_the_schema():
    rows = _doc_rows()
    in_file = _file_keys(tomllib.loads(default_config_text()))
    for key, field in _schema_keys().items():
        cell = rows[key]
        if field.default is _MISSING:
            assert "required" in cell, (key, cell)
            continue
        templated = any(p in key.split(".") for p in ("N", "NAME"))
        want = field.default if templated or key not in in_file else in_file[key]
        assert _doc_value(cell) == want, (key, cell, want)
