"""Every command that opens a tracking store refuses a bad one in one line (exit 2, no traceback, no store made):
a bogus scheme, a dead tracking server, a dead database server, a web server that is not MLflow. And the
leaderboard's --out, the submission's name and meta file are checked before anything is written."""

from __future__ import annotations

import functools
import http.server
import socket
import threading

import pytest

from benchmark import cli


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]  # nothing listens there once the block ends


class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):  # the test server's request log would land in the command's stderr
        pass


@pytest.fixture(scope="module")
def not_mlflow(tmp_path_factory):
    """A plain web server (an empty folder): it answers, with 404 on MLflow's /health."""
    handler = functools.partial(_Quiet,
                                directory=str(tmp_path_factory.mktemp("www")))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_address[1]}"
    server.shutdown()


def _store(kind: str, not_mlflow: str) -> tuple[str, list[str]]:
    port = _closed_port()
    return {
        "bogus": ("bogus://somewhere/x", ["unknown scheme 'bogus'"]),
        "dead-http": (f"http://127.0.0.1:{port}", [f"127.0.0.1:{port}", "no tracking server answers"]),
        "dead-postgres": (f"postgresql+psycopg://user:secret@127.0.0.1:{port}/mlflow",
                          [f"127.0.0.1:{port}", "no database server answers"]),
        "not-mlflow": (not_mlflow, ["not an MLflow tracking server", "HTTP 404"]),
    }[kind]


def _command(name: str, data, tmp_path) -> list[str]:
    preds = tmp_path / "preds.csv"
    preds.write_text("push_id,pred_0,pred_1,pred_2,pred_3,pred_4,pred_5\n")
    return {"leaderboard": ["leaderboard", "--out", str(tmp_path / "lb")],
            "sweep": ["sweep", "--data", str(data), "grid", "--models", "force_direction", "--seeds", "0"],
            "submit": ["submit", "--data", str(data), "--predictions", str(preds), "--name", "mine"]}[name]


@pytest.mark.parametrize("store", ["bogus", "dead-http", "dead-postgres", "not-mlflow"])
@pytest.mark.parametrize("command", ["leaderboard", "sweep", "submit"])
def test_a_bad_store_is_one_line(capsys, in_tmp, tiny_dataset, not_mlflow, command, store):
    uri, names = _store(store, not_mlflow)
    rc = cli.main([*_command(command, tiny_dataset, in_tmp), "--tracking-uri", uri])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert "tracking URI" in err and all(n in err for n in names), err
    assert "secret" not in err  # a database password is never printed
    assert not (in_tmp / "runs").exists() and not (in_tmp / "lb").exists()


@pytest.mark.parametrize("out, says", [("a-file", "exists and is not a folder"),
                                       ("a-file/below", "is not a folder, so"),
                                       ("/dev/null", "exists and is not a folder")])
def test_leaderboard_out_that_cannot_be_a_folder(capsys, in_tmp, out, says):
    (in_tmp / "a-file").write_text("x")
    rc = cli.main(["leaderboard", "--records", str(in_tmp), "--out", out])
    err = capsys.readouterr().err
    assert rc == 2 and says in err and "--out" in err and len(err.strip().splitlines()) == 1, err
    assert (in_tmp / "a-file").read_text() == "x"


@pytest.mark.parametrize("name", ["abc\n", "two\nlines", "x" * 65, "_underscore-first"])
def test_submit_refuses_a_name_that_would_split_a_row(capsys, in_tmp, tiny_dataset, name):
    rc = cli.main([*_command("submit", tiny_dataset, in_tmp)[:-1], name])
    err = capsys.readouterr().err
    assert rc == 2 and "--name" in err and not (in_tmp / "runs").exists()


def test_submit_refuses_a_meta_file_that_expands(capsys, in_tmp, tiny_dataset):
    bomb = in_tmp / "meta.yaml"  # 5 levels of 8 aliases: ~330 bytes on disk, ~1.3 MB once expanded
    levels = ['a: &a ["xxxxxxxxxx","xxxxxxxxxx","xxxxxxxxxx","xxxxxxxxxx"]']
    for i, (name, prev) in enumerate(zip("bcde", "abcd")):
        levels.append(f"{name}: &{name} [{', '.join([f'*{prev}'] * 8)}]")
    bomb.write_text("\n".join(levels) + "\n")
    assert bomb.stat().st_size < 400
    rc = cli.main([*_command("submit", tiny_dataset, in_tmp), "--meta", str(bomb)])
    err = capsys.readouterr().err
    assert rc == 2 and "--meta" in err and "longer than" in err and len(err.strip().splitlines()) == 1, err
    assert not (in_tmp / "runs").exists()


def test_submit_refuses_a_meta_value_on_several_lines(capsys, in_tmp, tiny_dataset):
    meta = in_tmp / "meta.yaml"
    meta.write_text("method: mine\nnotes: |\n  first\n  second\n")
    rc = cli.main([*_command("submit", tiny_dataset, in_tmp), "--meta", str(meta)])
    err = capsys.readouterr().err
    assert rc == 2 and "'notes' spans several lines" in err
