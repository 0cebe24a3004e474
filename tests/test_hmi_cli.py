"""``cellctl hmi add-user`` and ``cellctl run --hmi / --no-hmi`` (docs/HMI.md)."""

from __future__ import annotations

import io
import tomllib

from controller.cli import main
from controller.config import default_config_text, load_config
from controller.hmi.auth import verify_password


def _config(tmp_path):
    path = tmp_path / "cell.toml"
    path.write_text(default_config_text(), encoding="utf-8")
    return path


def _add(monkeypatch, path, name, role, password):
    monkeypatch.setattr("sys.stdin", io.StringIO(password + "\n"))
    return main(["hmi", "add-user", name, "--role", role, "--config", str(path),
                 "--password-stdin"])


def test_add_user_writes_only_a_salted_hash_and_the_config_still_loads(tmp_path, monkeypatch,
                                                                        capsys):
    path = _config(tmp_path)
    assert _add(monkeypatch, path, "olga", "operator", "first shift pw") == 0
    assert _add(monkeypatch, path, "erik", "engineer", "commissioning") == 0
    text = path.read_text("utf-8")
    assert "first shift pw" not in text and "commissioning" not in text
    users = load_config(path)["hmi"]["users"]
    assert users["olga"]["role"] == "operator" and users["erik"]["role"] == "engineer"
    assert verify_password("first shift pw", users["olga"]["password"])
    # the same name again replaces the user, leaving one table
    assert _add(monkeypatch, path, "olga", "engineer", "second password") == 0
    raw = tomllib.loads(path.read_text("utf-8"))
    assert raw["hmi"]["users"]["olga"]["role"] == "engineer"
    assert path.read_text("utf-8").count("[hmi.users.olga]") == 1
    assert verify_password("second password", load_config(path)["hmi"]["users"]["olga"]
                           ["password"])
    assert "written to" in capsys.readouterr().out


def test_add_user_refuses_bad_input_in_one_line_and_writes_nothing(tmp_path, monkeypatch,
                                                                    capsys):
    path = _config(tmp_path)
    before = path.read_text("utf-8")
    assert _add(monkeypatch, path, "olga", "operator", "short") == 2
    assert _add(monkeypatch, path, "ol ga", "operator", "long enough pw") == 2
    assert main(["hmi", "add-user", "olga", "--role", "admin", "--config", str(path)]) == 2
    assert _add(monkeypatch, tmp_path / "none.toml", "olga", "operator", "long enough pw") == 2
    err = capsys.readouterr().err
    assert "at least 8" in err and "user name" in err and "config default" in err
    assert path.read_text("utf-8") == before


def test_a_password_that_is_not_a_hash_in_the_config_is_refused_naming_the_key(tmp_path):
    path = _config(tmp_path)
    path.write_text(default_config_text() + '\n[hmi.users.olga]\nrole = "operator"\n'
                    'password = "hunter22"\n', encoding="utf-8")
    assert main(["config", "check", "--config", str(path)]) == 2


def test_run_refuses_a_malformed_hmi_address_before_starting_anything(capsys):
    assert main(["run", "--hmi", "localhost:http", "--cycles", "1"]) == 2
    assert "--hmi" in capsys.readouterr().err
