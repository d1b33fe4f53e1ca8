"""``siptraj``'s command line: errors a user can fix exit with code 2 and a message naming the field."""

from __future__ import annotations

from siptraj.cli import main as cli_main


def test_cli_errors_are_clear(tmp_path, tiny_bench, capsys):
    data = tiny_bench
    cfg = tmp_path / "bad.toml"
    cfg.write_text('preset = "cpu"\nhidden_dim = "big"\n')
    assert cli_main(["train", "--data", str(data), "--out", str(tmp_path / "r"), "--config", str(cfg)]) == 2
    assert "hidden_dim: expected an integer" in capsys.readouterr().err
    assert cli_main(["eval", "--model", str(tmp_path / "nothing"), "--data", str(data)]) == 2
    assert "config.json: missing" in capsys.readouterr().err
