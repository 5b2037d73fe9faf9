import pytest

from trials.cli import main


def test_help_lists_the_subcommands(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    assert "demo" in capsys.readouterr().out


def test_demo_prints_episodes_and_a_summary(capsys):
    assert main(["demo", "--shape", "box", "--episodes", "2", "--seed", "3"]) == 0
    out = capsys.readouterr().out
    assert out.count("  ep ") == 2 and "summary: lift" in out


def test_demo_json_lines_carry_the_steps(capsys):
    import json

    assert main(["demo", "--shape", "box", "--episodes", "1", "--json"]) == 0
    line = [l for l in capsys.readouterr().out.splitlines() if l.startswith("{")][0]
    rec = json.loads(line)
    assert {"perturbation", "steps", "lift_success", "task_success", "probes"} <= set(rec)


def test_bad_arguments_fail_with_the_option_named(capsys):
    for argv, names in ((["demo", "--shape", "teapot"], ("--shape", "teapot")), (["demo", "--episodes", "0"], ("--episodes",))):
        with pytest.raises(SystemExit) as e:
            main(argv)
        err = capsys.readouterr().err
        assert e.value.code == 2 and all(n in err for n in names), err


def test_twin_demo_performs_a_probe_and_a_grasp(capsys):
    assert main(["twin-demo", "--object", "cube", "--perturbation", "none"]) == 0
    out = capsys.readouterr().out
    assert "camera front_left" in out and "camera front_right" in out
    assert "sweep along +x through the nominal centre: HIT" in out
    assert "held through the 5 cm lift" in out  # unperturbed, the stale grasp holds
    assert "x real time" in out


def test_viewer_without_a_display_says_so_and_carries_on(monkeypatch, capsys):
    for var in ("DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(var, raising=False)
    assert main(["twin-demo", "--object", "cube", "--viewer", "--perturbation", "none"]) == 0
    out = capsys.readouterr()
    assert "--viewer: no display found" in out.err and "stale grasp" in out.out


@pytest.mark.parametrize("argv, says", [
    (["--backend", "emulated", "--realism", "lab"], "--realism shapes the twin's world (--backend sim)"),
    (["--backend", "real", "--calibration", "cal", "--realism-factors", "camera"],
     "--realism-factors, --calibration shape the twin's world"),
    (["--realism", "moon"], "--realism: unknown profile 'moon'; choose nominal, lab"),
    (["--realism", "lab", "--realism-factors", "camera,wind"], "--realism-factors: unknown wind"),
    (["--calibration", "no-such-dir"], "--calibration: no-such-dir is not a directory"),
])
def test_the_twins_world_options_are_checked_before_anything_runs(tmp_path, capsys, argv, says):
    out = tmp_path / "run"
    rc = main(["trial", "--object", "hammer", "--episodes", "1", "--out", str(out), "--quiet", *argv])
    err = capsys.readouterr().err
    assert rc == 2 and says in err and err.count("\n") == 1, err
    assert not out.exists()


# ----- the rough edges a new user met, each a one-line error or a clear line now -------------------
@pytest.mark.parametrize("argv", [
    ["trial", "--object", "hammer", "--episodes", "1"],
    ["bench", "--objects", "cube", "--methods", "ag", "--episodes", "1"],
])
def test_out_naming_an_existing_file_is_a_one_line_error(tmp_path, capsys, argv):
    f = tmp_path / "notes.txt"
    f.write_text("mine\n")
    assert main([*argv, "--out", str(f), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"--out: {f} is a file" in err and err.count("\n") == 1
    assert f.read_text() == "mine\n"  # nothing lost


def test_capture_out_naming_a_file_is_a_one_line_error(tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("mine\n")
    assert main(["capture", "--out", str(f)]) == 2  # was a NotADirectoryError traceback
    err = capsys.readouterr().err
    assert err == f"dagrd capture: --out: {f} is a file; name a directory (new or empty)\n"
    assert f.read_text() == "mine\n"


@pytest.mark.parametrize("argv, names", [
    (["trial", "--object", "hammer", "--episodes", "0", "--out", "X"], "argument --episodes: 0 must be at least 1"),
    (["bench", "--episodes", "0", "--out", "X"], "argument --episodes: 0 must be at least 1"),
    (["trial", "--object", "hammer", "--method", "pi", "--out", "X"], "argument --method: invalid choice: 'pi'"),
])
def test_a_bad_option_is_two_lines_under_its_own_command(capsys, argv, names):
    """The command's name and a pointer to its help, then the problem (argparse printed the whole
    usage first: 16 lines for a mistyped --method; --episodes 0 was refused under dagrd's usage)."""
    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err.splitlines()
    command = f"dagrd {argv[0]}"
    assert e.value.code == 2 and len(err) == 2, err
    assert err[0] == f"{command}: see `{command} --help` for every option"
    assert err[1].startswith(f"{command}: error: {names}"), err


def test_calibrate_out_under_or_at_an_existing_file_is_a_one_line_error(tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("x")
    for out, says in ((f, f"--out: {f} is a file"), (f / "fsr.toml", f"--out: {f} is a file, so")):
        assert main(["calibrate", "fsr", "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert says in err and err.count("\n") == 1


def test_the_calibration_procedure_lengths_are_checked_and_reach_the_procedure(tmp_path, capsys):
    for argv, says in ((["gripper", "--rest-s", "1"], "--rest-s: only the contact calibrations"),
                       (["ft", "--presses", "2"], "--presses: the wrist's trigger comes from its rest noise")):
        assert main(["calibrate", *argv, "--out", str(tmp_path)]) == 2
        assert says in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["calibrate", "fsr", "--validate-presses", "0"])
    assert "--validate-presses: 0 must be at least 1" in capsys.readouterr().err
    assert main(["calibrate", "ft", "--out", str(tmp_path), "--validate-rest-s", "1.5", "--validate-presses", "3"]) == 0
    assert "validation: 0 false triggers in 1.5 s at rest; 3 of 3 presses detected" in capsys.readouterr().out


def test_a_plan_nobody_can_confirm_reads_as_no_in_one_line(tmp_path, monkeypatch):
    """The real backend's operator at a prompt whose standard input is not a terminal and empty."""
    import io

    from trials.lab.virtual_backend import emulated_backend
    from trials.episodes.operators import ConsoleOperator
    from trials.episodes.spec import TrialSpec
    from trials.lab.trial import run_lab_trial

    spec = TrialSpec("hammer", "da-grd-pi", episodes=1)
    lab, devices, _, grounder = emulated_backend(spec, tmp_path)
    monkeypatch.setattr("sys.stdin", io.StringIO(""))
    lines = []
    op = ConsoleOperator(echo=lambda *a: None)  # it asks with input(), as on the robot
    assert run_lab_trial(spec, lab, tmp_path / "run", op, backend="emulated", devices=devices, grounder=grounder,
                         progress=False, echo=lines.append).declined
    assert lines == ["not started: standard input is closed, so nobody confirmed the plan (--yes starts without asking)"]
    assert not (tmp_path / "run" / "episodes.jsonl").exists()


def test_an_obj_mesh_whose_text_is_not_utf8_loads(tmp_path):
    from sim_twin.objects import object_from_mesh

    path = tmp_path / "maquette.obj"
    path.write_bytes("# modèle créé par José\n".encode("latin-1") + b"v 0 0 0\nv 0.06 0 0\nv 0 0.06 0\nv 0 0 0.06\n"
                     b"f 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n")
    obj = object_from_mesh(str(path), mass=0.1)
    assert obj.name == "maquette"


@pytest.mark.parametrize("value", ["0", "-2", "nan", "fast"])
def test_speedup_must_be_a_positive_number(capsys, value):
    with pytest.raises(SystemExit) as e:
        main(["trial", "--backend", "emulated", "--object", "hammer", "--speedup", value, "--out", "x"])
    assert e.value.code == 2 and "--speedup" in capsys.readouterr().err


def test_a_trial_needs_an_object(capsys):
    with pytest.raises(SystemExit) as e:
        main(["trial", "--out", "x"])
    assert e.value.code == 2 and "one of the arguments --object --object-mesh is required" in capsys.readouterr().err


def test_version(capsys):
    from importlib.metadata import version

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"dagrd {version('dagrd')}"


def _parsers(parser):
    import argparse

    yield parser
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for p in a.choices.values():
                yield from _parsers(p)


def test_every_option_has_help_that_says_its_default():
    import argparse

    from trials.cli import build_parser

    for p in _parsers(build_parser()):
        text = p.format_help()
        for a in p._actions:
            if isinstance(a, (argparse._HelpAction, argparse._VersionAction, argparse._SubParsersAction)):
                continue
            assert a.help, f"{p.prog} {a.dest}: no help"
            if a.option_strings and a.default not in (None, False) and a.default is not argparse.SUPPRESS:
                assert "default" in p._get_formatter()._get_help_string(a), f"{p.prog} {a.option_strings[0]}"
        assert "(default: None)" not in text and "(default: False)" not in text, p.prog


def test_the_bench_perturbation_help_names_only_its_choices():
    from trials.cli import build_parser

    bench = next(p for p in _parsers(build_parser()) if p.prog.endswith(" bench"))
    action = next(a for a in bench._actions if a.dest == "perturbation")
    assert action.choices == ("random", "wide", "none") and "free" not in action.help and "any yaw" in action.help


def test_resume_says_what_it_skipped_and_what_it_runs_again(tmp_path, capsys):
    import json

    from trials.results.log import INTERRUPTED

    out = tmp_path / "run"
    base = ["trial", "--object", "cube", "--method", "ag", "--perturbation", "none", "--out", str(out), "--quiet"]
    assert main([*base, "--episodes", "1"]) == 0
    with open(out / "episodes.jsonl", "a") as f:  # episode 1 was cut short by Ctrl-C
        f.write(json.dumps({"method": "ag", "object": "cube", "episode": 1, "seed": 0, "outcome": "aborted",
                            "lift_success": False, "task_success": False, "probes": None,
                            "abort_reason": INTERRUPTED}) + "\n")
    capsys.readouterr()
    assert main([*base, "--episodes", "3", "--resume"]) == 0
    line = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("--resume"))
    assert line == ("--resume: 1 episode(s) logged already, skipped; 2 to run, 1 of them again after an "
                    "interruption (cube:ag:1)")


def test_progress_is_a_bar_with_rate_and_time_left():
    import io

    from trials.episodes.trial import Progress

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    term = Terminal()
    bar = Progress(4, already=1, stream=term)
    bar.update({"lift_success": True, "task_success": False})
    bar.close()
    text = term.getvalue()
    assert "2/4" in text and "ep/s" in text or "s/ep" in text
    assert "<" in text and "lift 100% task 0%" in text  # elapsed<remaining, and the running rates
    quiet = io.StringIO()  # not a terminal: no bar in a log file
    Progress(4, stream=quiet).close()
    assert quiet.getvalue() == ""


def test_the_emulated_backend_checks_a_part_box_as_the_robot_does(tmp_path, capsys):
    """--backend emulated runs the real backend's grounder on the virtual lab's recordings: a box
    outside the camera's image is refused in one line naming it, as on the robot."""
    rc = main(["trial", "--backend", "emulated", "--object", "hammer", "--part-box", "handle:0:300,200,900,900",
               "--episodes", "1", "--out", str(tmp_path / "run"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "--part-box handle:0:300,200,900,900: the box leaves camera 0's 320 x 240 image" in err, err
    assert err.count("\n") == 1


def test_a_lab_like_object_not_yet_written_says_which_command_writes_it(tmp_path, capsys):
    """`dagrd capture --object-mesh objects/mug.stl` failed with 'no such mesh file' and nothing
    said that `dagrd objects` writes the set."""
    missing = tmp_path / "objects" / "mug.stl"
    assert main(["capture", "--object-mesh", str(missing), "--out", str(tmp_path / "cap")]) == 2
    err = capsys.readouterr().err
    assert f"`dagrd objects --out {missing.parent}` writes them" in err and err.count("\n") == 1
    assert main(["trial", "--object", "mug", "--episodes", "1", "--out", str(tmp_path / "run")]) == 2
    assert "`dagrd objects --out objects` writes them, then --object-mesh objects/mug.stl" in capsys.readouterr().err


def test_method_groups_combine_with_each_other_and_with_names():
    """``--methods all,ablation`` (the headline's run) was refused as 'unknown all, ablation'."""
    from dagrd.policies import ABLATION, MAIN_METHODS
    from drivers.errors import InputError
    from trials.episodes.bench import KNOWN_METHODS, METHOD_GROUPS, parse_list

    both = parse_list("all,ablation", KNOWN_METHODS, "--methods", METHOD_GROUPS)
    assert both == list(dict.fromkeys((*MAIN_METHODS, *ABLATION)))  # in order, each once
    assert parse_list("lgws-a, ablation", KNOWN_METHODS, "--methods", METHOD_GROUPS)[:2] == ["lgws-a", "da-grd-pi"]
    with pytest.raises(InputError, match="--methods: unknown abaltion; choose from all, ablation"):
        parse_list("all,abaltion", KNOWN_METHODS, "--methods", METHOD_GROUPS)
