"""Part J item 7, the small ones without a ROS graph (the SIGINT one is test/test_sigint.py).

- ``hexapod-plan check FILE`` refuses a FILE it cannot read (suffix, existence, a directory, its content) before
  the clearance table is built (~36 s on first use): the table builder is replaced by one that fails if called.
- ``hexapod-sysid identify`` refuses bad arguments (a bag that is not one) in one line, with no progress bar.
- ``total_mass.png``'s title (and its second line, the legend) lies inside the figure, also for a one-column
  (SISO) grid and a long bag name; every y axis of ``frf.png`` and of the grids carries its unit.
"""
from __future__ import annotations

import os
from types import SimpleNamespace

import numpy as np
import pytest

from hexapod_ros.cli import plan as plan_cli
from hexapod_ros.cli import sysid as sysid_cli
from hexapod_ros.io import sysid_plots
from hexapod_ros.io.trajectory import write_csv


def one_line(err: str, named: str) -> str:
    """The single line of ``err`` (no progress bar, no traceback), which names ``named``."""
    lines = [line for line in err.splitlines() if line.strip()]  # splitlines: a tqdm bar's \r counts as a line
    assert len(lines) == 1, repr(err)
    assert named in lines[0] and "Traceback" not in err, err
    return lines[0]


# ---------------------------------------------------------------------------------------------- hexapod-plan
@pytest.fixture
def table_calls(monkeypatch):
    """Replace the clearance table builder of hexapod-plan: it fails if called before the file was refused."""
    calls = []

    def builder(hexapod, progress=True, **kw):
        calls.append(hexapod)
        raise AssertionError("the clearance table was built before the FILE argument was checked")
    monkeypatch.setattr(plan_cli, "table_for_hexapod", builder)
    return calls


def _bad_file(tmp_path, kind):
    if kind == "json":
        p = tmp_path / "design.json"
        p.write_text('{"lines": [1, 2, 3]}\n')
    elif kind == "missing":
        p = tmp_path / "missing.csv"
    elif kind == "directory":
        p = tmp_path / "folder.csv"
        p.mkdir()
    elif kind == "content":
        p = tmp_path / "broken.csv"
        p.write_text("t,x\n0,0\n0.001\n")
    return p


@pytest.mark.parametrize("kind, needle", [("json", "unknown trajectory format '.json'"), ("missing", "no such file"),
                                          ("directory", "is a directory"), ("content", "broken.csv")])
def test_plan_check_refuses_a_bad_file_before_building_the_clearance_table(capsys, tmp_path, table_calls, kind,
                                                                            needle):
    p = _bad_file(tmp_path, kind)
    code = plan_cli.main(["check", str(p)])  # with the clearance table (no --no-clearance)
    err = capsys.readouterr().err
    assert code == 2, err
    assert needle in one_line(err, p.name)
    assert table_calls == []


def test_plan_move_refuses_a_trajectory_before_building_the_clearance_table(capsys, tmp_path, table_calls):
    p = tmp_path / "traj.csv"
    write_csv(p, np.arange(3) * 0.01, np.zeros((3, 6)))
    code = plan_cli.main(["move", str(p), "--out", str(tmp_path / "o.csv")])
    err = capsys.readouterr().err
    assert code == 2 and "'move' takes a pose sequence" in one_line(err, "traj.csv")
    assert table_calls == [] and not (tmp_path / "o.csv").exists()


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads a file without read permission")
def test_plan_check_refuses_an_unreadable_file_before_building_the_clearance_table(capsys, tmp_path, table_calls):
    p = tmp_path / "locked.csv"
    write_csv(p, np.arange(3) * 0.01, np.zeros((3, 6)))
    p.chmod(0)
    try:
        code = plan_cli.main(["check", str(p)])
    finally:
        p.chmod(0o644)
    err = capsys.readouterr().err
    assert code == 2 and "cannot read" in one_line(err, "locked.csv") and table_calls == []


def test_plan_check_of_a_good_file_still_uses_the_clearance_table(capsys, tmp_path, monkeypatch, ref):
    calls = []
    monkeypatch.setattr(plan_cli, "table_for_hexapod", lambda hexapod, progress=True: calls.append(progress))
    traj = ref.move([0.01, 0.0, 0.0, 0.0, 0.0, 0.0], 1.0, 200.0, hold=0.2)
    p = tmp_path / "safe.csv"
    write_csv(p, traj.times, traj.poses())
    assert plan_cli.main(["check", str(p), "--quiet"]) == 0, capsys.readouterr().err
    assert calls == [False]


# --------------------------------------------------------------------------------------------- hexapod-sysid
def _bad_bag(tmp_path, kind):
    if kind == "json":
        p = tmp_path / "design.json"
        p.write_text('{"lines": [1, 2, 3]}\n')
    elif kind == "empty directory":
        p = tmp_path / "campaign"
        p.mkdir()
    elif kind == "garbage mcap":
        p = tmp_path / "campaign.mcap"
        p.write_bytes(b"not an mcap file\n" * 10)
    elif kind == "garbage metadata":
        p = tmp_path / "campaign2"
        p.mkdir()
        (p / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    return p


@pytest.mark.parametrize("kind", ["json", "empty directory", "garbage mcap", "garbage metadata"])
def test_identify_refuses_a_bad_bag_in_one_line_without_a_progress_bar(capsys, tmp_path, kind):
    bag = _bad_bag(tmp_path, kind)
    code = sysid_cli.main(["identify", str(bag), "--out", str(tmp_path / "out")])  # no --quiet: a bar would show
    err = capsys.readouterr().err
    assert code == 2, err
    line = one_line(err, bag.name)
    assert "%|" not in err and "exp/s" not in err, repr(err)
    assert line.startswith("hexapod-sysid: error:")
    assert not (tmp_path / "out").exists()


def test_identify_refuses_a_bad_option_without_a_progress_bar(capsys, tmp_path):
    bag = _bad_bag(tmp_path, "empty directory")
    code = sysid_cli.main(["identify", str(bag), "--out", str(tmp_path / "out"), "--delay", "2"])
    err = capsys.readouterr().err
    assert code == 2 and "%|" not in err
    one_line(err, "--delay")


def test_the_progress_bar_starts_with_the_work(capsys):
    step, close = sysid_cli._bar(1, "identify", quiet=False)
    assert capsys.readouterr().err == ""  # nothing yet: an error now would be the only line
    step(1, 2)
    step(2, 2)
    close()
    assert "identify" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------------------ plots
def _identification(dofs):
    """A small identification result of the shape write_identification_plots reads (no estimation needed)."""
    f = np.linspace(0.4, 2.3, 8)
    solid = np.diag([16.67, 16.67, 16.67, 0.62, 0.62, 0.10])
    total = np.repeat(solid[None], f.size, axis=0) * (1 + 0.05 * np.sin(f))[:, None, None]
    damping = np.repeat(np.diag([3.0, 3.0, 3.0, 0.2, 0.2, 0.05])[None], f.size, axis=0)
    G = np.linalg.inv(total - 1j * damping / (2 * np.pi * f)[:, None, None])
    return SimpleNamespace(frequencies_hz=f, excited_dofs=list(dofs), H_std=np.full((f.size, 6, 6), 0.1),
                           total_mass=total, damping=damping, solid_mass=solid, G=G,
                           G_std=np.abs(G) * 0.01, delay_s=0.0411)


LONG_TITLE = "(dry_cylinder_surge_2026-12-17T10-41-07_realization-pairs; input measured, aligned by trigger_edge)"


@pytest.fixture(scope="module")
def figures(tmp_path_factory):
    """{excited DOFs: [total mass, damping, frf] Figures} as write_identification_plots makes them; each is laid
    out and drawn as for its PNG (its savefig only draws: the encoding is not under test)."""
    made = {}
    real = sysid_plots._figure

    def capture(w, h):
        fig = real(w, h)
        fig.savefig = lambda path, **kw: fig.canvas.draw()
        made.setdefault(key, []).append(fig)
        return fig
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sysid_plots, "_figure", capture)
        for key in (("x",), ("x", "roll")):
            sysid_plots.write_identification_plots(tmp_path_factory.mktemp("plots"), _identification(key), None,
                                                   LONG_TITLE)
    return made


def _inside(fig) -> None:
    title = fig._suptitle
    assert title is not None and title.get_text().strip()
    ext = title.get_window_extent(fig.canvas.get_renderer())
    box = fig.bbox
    assert box.x0 <= ext.x0 and ext.x1 <= box.x1 and box.y0 <= ext.y0 and ext.y1 <= box.y1, \
        (title.get_text(), ext, box)


@pytest.mark.parametrize("dofs", [("x",), ("x", "roll")], ids=["SISO", "two DOFs"])
def test_the_subtitles_lie_inside_their_figures(figures, dofs):
    assert len(figures[dofs]) == 3
    for fig in figures[dofs]:
        _inside(fig)
    mass_title = figures[dofs][0]._suptitle.get_text()
    assert "solid mass" in mass_title and "excited DOFs" in mass_title  # the legend line is kept, wrapped


def test_frf_and_grid_axes_carry_units(figures):
    mass, damping, frf = figures[("x", "roll")]
    rows = np.asarray(frf.axes).reshape(2, 4)
    expect = {"x": ("1/kg", "kg", "N s/m"), "roll": ("1/(kg m^2)", "kg m^2", "N m s/rad")}
    for row, dof in zip(rows, ("x", "roll")):
        g, phase, m, c = (ax.get_ylabel() for ax in row)
        assert g.endswith(f"({expect[dof][0]})"), g
        assert phase.endswith("(deg)"), phase
        assert m.startswith("total mass") and m.endswith(f"({expect[dof][1]})"), m
        assert c.startswith("damping") and c.endswith(f"({expect[dof][2]})"), c
    # the 6 x 2 grids: every panel's y axis in the unit of its element (force channel i, motion of DOF j)
    for fig, diag in ((mass, ("kg", "kg m^2")), (damping, ("N s/m", "N m s/rad"))):
        panels = np.asarray(fig.axes).reshape(6, 2)
        assert panels[0, 0].get_ylabel() == diag[0] and panels[3, 1].get_ylabel() == diag[1]
        assert all(ax.get_ylabel() for ax in panels.ravel())

