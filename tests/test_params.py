import math

import pytest

from atls_gym.params import PREMIER_INTRIGUE, BoatParams, describe

TABLE_I = dict(m11=5251.26, m22=4077.23, m23=13.29, m32=1251.01, m33=16373.0, Xu=-40.0, Xuu=-288.8,
               Yv=-2159.93, Yvv=-1958.61, Yr=-1121.8, Nv=-2300.0, Nvv=3190.9, Nr=-14208.2, Nrr=-53206.72,
               rho=998.12, KT=0.44)


def test_defaults_are_table_i_and_design_values():
    for name, value in TABLE_I.items():
        assert getattr(PREMIER_INTRIGUE, name) == value, name
    p = PREMIER_INTRIGUE
    assert p.neutral_rpm == 630.0
    assert p.prop_diameter == 0.394 and p.gear_ratio == 2.14
    assert p.azimuth_max == pytest.approx(math.radians(35))
    assert (p.cdt, p.cdl_af_bow, p.cdl_af_stern, p.delta) == (0.90, 0.55, 0.60, 0.60)


def test_every_field_documents_unit_and_source():
    from dataclasses import fields
    for f in fields(BoatParams):
        assert "unit" in f.metadata and f.metadata.get("source"), f.name
    assert "m11" in describe() and "Table I" in describe()


@pytest.mark.parametrize("field,value", [("m11", 0.0), ("m33", -1.0), ("rho", float("nan")),
                                         ("Xu", float("inf")), ("prop_diameter", -0.1), ("KT", "0.44")])
def test_validation_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        PREMIER_INTRIGUE.replace(**{field: value})


def test_unknown_field_rejected():
    with pytest.raises(ValueError, match="bogus"):
        PREMIER_INTRIGUE.replace(bogus=1.0)


def test_toml_round_trip(tmp_path):
    other = PREMIER_INTRIGUE.replace(name='My "boat"\\ \r\n\x01\x7f é', m11=6000.0, Nvv=-12.5)
    path = tmp_path / "boat.toml"
    other.to_toml(path)
    assert BoatParams.from_toml(path) == other
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left behind


def test_partial_toml_keeps_defaults(tmp_path):
    path = tmp_path / "b.toml"
    path.write_text("m11 = 6000.0\n")
    p = BoatParams.from_toml(path)
    assert p.m11 == 6000.0 and p.m22 == PREMIER_INTRIGUE.m22


@pytest.mark.parametrize("text,match", [("m11 = -3.0\n", "m11"), ("wings = 2\n", "wings"), ("m11 = = \n", "TOML")])
def test_bad_toml(tmp_path, text, match):
    path = tmp_path / "b.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        BoatParams.from_toml(path)


def test_missing_file_names_it(tmp_path):
    with pytest.raises(ValueError, match="nope.toml"):
        BoatParams.from_toml(tmp_path / "nope.toml")


def test_record_has_every_numeric_field():
    rec = PREMIER_INTRIGUE.as_record()
    assert rec.dtype.names == BoatParams.numeric_fields()
    assert rec[0]["m33"] == 16373.0
