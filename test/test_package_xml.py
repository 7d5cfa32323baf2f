"""package.xml against the imports the code makes, and against the pins of requirements.txt (read with ``ast``;
nothing is imported, no launch, no DDS).

- every foreign top-level module that hexapod_ros/ imports (at the top, in a function or a ``try``) is an
  ``exec_depend``; what test/ imports is an ``exec_depend`` or a ``test_depend``; what setup.py imports a
  ``buildtool_depend``; the message packages named in hexapod_ros/contract.py count as imports of hexapod_ros/ (the
  replay node imports them by name);
- every dependency in package.xml is imported by something (no stale entries), and every row of :data:`DEPS` is used
  and declared;
- a pip package without a rosdep key is a comment ``pip-only <tag> NAME==VERSION: why`` in package.xml, an optional
  hardware SDK ``optional <tag> KEY[==VERSION]: why``; every version a note names is the pin of requirements.txt, and
  every pip package of :data:`DEPS` is pinned there (``name==version``).

The rosdep keys were looked up in ros/rosdistro (rosdep/python.yaml, rosdep/base.yaml and jazzy/distribution.yaml,
commit 8468e88c of 2026-08-22): python3-numpy, -scipy, -numba, -yaml, -ruamel.yaml, -matplotlib, -opencv, -tqdm,
-pytest, -hypothesis, -catkin-pkg and -setuptools are system packages; python3-rosbags-pip, python-fcl-pip,
mcap-ros2-support and python3-pypylon-pip are pip keys; capytaine, mcap and nidaqmx have no key.
"""
from __future__ import annotations

import ast
import re
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import pytest
from catkin_pkg.package import parse_package

ROOT = Path(__file__).resolve().parents[1]
PACKAGE_XML = ROOT / "package.xml"
REQUIREMENTS = ROOT / "requirements.txt"

#: THE table: top-level import name -> (its package.xml key, its pip requirement in requirements.txt or None)
DEPS = {
    # ROS 2: package names (the pip venv has them as the ros-* wheels that requirements.txt pins)
    "rclpy": ("rclpy", "ros-rclpy"),
    "ament_index_python": ("ament_index_python", "ros-ament-index-python"),
    "builtin_interfaces": ("builtin_interfaces", "ros-builtin-interfaces"),
    "rcl_interfaces": ("rcl_interfaces", "ros-rcl-interfaces"),
    "std_msgs": ("std_msgs", "ros-std-msgs"),
    "std_srvs": ("std_srvs", "ros-std-srvs"),
    "geometry_msgs": ("geometry_msgs", "ros-geometry-msgs"),
    "sensor_msgs": ("sensor_msgs", "ros-sensor-msgs"),
    "diagnostic_msgs": ("diagnostic_msgs", "ros-diagnostic-msgs"),
    "hexapod_msgs": ("hexapod_msgs", None),                      # msg_defs/ of this repository
    "lifecycle_msgs": ("lifecycle_msgs", "ros-lifecycle-msgs"),  # the tests drive the lifecycle nodes' services
    # Python libraries with a rosdep key
    "numpy": ("python3-numpy", "numpy"),
    "scipy": ("python3-scipy", "scipy"),
    "numba": ("python3-numba", "numba"),
    "yaml": ("python3-yaml", "PyYAML"),
    "ruamel": ("python3-ruamel.yaml", "ruamel.yaml"),
    "matplotlib": ("python3-matplotlib", "matplotlib"),
    "cv2": ("python3-opencv", "opencv-python-headless"),
    "tqdm": ("python3-tqdm", "tqdm"),
    "rosbags": ("python3-rosbags-pip", "rosbags"),
    "fcl": ("python-fcl-pip", "python-fcl"),
    # no rosdep key: a pip-only note in package.xml, keyed by the pip name
    "capytaine": ("capytaine", "capytaine"),
    "mcap": ("mcap", "mcap"),
    # optional hardware SDKs: an optional note
    "nidaqmx": ("nidaqmx", "nidaqmx"),
    "pypylon": ("python3-pypylon-pip", None),                    # not pinned: it goes with the Basler pylon SDK
    # build (setup.py) and tests
    "setuptools": ("python3-setuptools", "setuptools"),
    "pytest": ("python3-pytest", "pytest"),
    "hypothesis": ("python3-hypothesis", "hypothesis"),
    "mcap_ros2": ("mcap-ros2-support", "mcap-ros2-support"),
    "catkin_pkg": ("python3-catkin-pkg", "catkin-pkg"),
}

EXEC, TEST, BUILD = "exec_depend", "test_depend", "buildtool_depend"
#: what each part of the tree imports may be declared as (``depend`` is build + exec)
SCOPES = {"hexapod_ros": (EXEC, "depend"), "test": (TEST, EXEC, "depend"), "setup.py": (BUILD, "depend")}
TAGS = (EXEC, TEST, BUILD, "depend", "build_depend", "build_export_depend", "doc_depend")
NOTE = re.compile(r"\s*(pip-only|optional)\s+(" + "|".join(TAGS) + r")\s+([A-Za-z0-9_.\-]+?)(?:==([^\s:]+))?\s*:")
MSG_TYPE = re.compile(r"([a-z][a-z0-9_]*)/(?:msg|srv|action)/[A-Z]\w*")


@dataclass(frozen=True)
class Dep:
    tag: str             # exec_depend, test_depend, ...
    key: str             # the rosdep key (a pip name for a pip-only note)
    note: str = ""       # "" (an element), "pip-only" or "optional" (a comment)
    version: str = ""    # the pin a note names

    def __str__(self):
        if not self.note:
            return f"<{self.tag}>{self.key}</{self.tag}>"
        return f"{self.note} {self.tag} {self.key}" + (f"=={self.version}" if self.version else "")


# ------------------------------------------------------------------------------------------------ reading
def imports(source: str, filename: str = "<src>", contract: bool = False) -> list:
    """``(top-level module, line)`` of every absolute import in ``source`` (anywhere: functions, ``try`` blocks),
    ``pytest.importorskip("x")`` too; with ``contract``, also the packages of message type names (``pkg/msg/T``)."""
    out = []
    for node in ast.walk(ast.parse(source, filename=filename)):
        if isinstance(node, ast.Import):
            out += [(a.name.split(".")[0], node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            out.append((node.module.split(".")[0], node.lineno))
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "importorskip"
              and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            out.append((node.args[0].value.split(".")[0], node.lineno))
        elif contract and isinstance(node, ast.Constant) and isinstance(node.value, str):
            hit = MSG_TYPE.fullmatch(node.value)
            if hit:
                out.append((hit.group(1), node.lineno))
    return out


def scan(root: Path = ROOT) -> dict:
    """scope -> {foreign top-level module: [where it is imported, ...]} for hexapod_ros/, test/ and setup.py."""
    own = {"hexapod_ros"} | {p.stem for p in (root / "test").rglob("*.py")}     # the package and the test helpers
    files = {"hexapod_ros": sorted((root / "hexapod_ros").rglob("*.py")),
             "test": sorted((root / "test").rglob("*.py")), "setup.py": [root / "setup.py"]}
    found = {}
    for scope, paths in files.items():
        names = found.setdefault(scope, {})
        for path in paths:
            rel = path.relative_to(root).as_posix()
            for name, line in imports(path.read_text(), rel, contract=rel == "hexapod_ros/contract.py"):
                if name not in sys.stdlib_module_names and name not in own:
                    names.setdefault(name, []).append(f"{rel}:{line}")
    return found


def read_package_xml(text: str) -> list:
    """The dependencies of a package.xml: its ``*_depend`` elements and its pip-only / optional notes."""
    root = ET.fromstring(text, parser=ET.XMLParser(target=ET.TreeBuilder(insert_comments=True)))
    deps = []
    for el in root:
        if el.tag is ET.Comment:
            hit = NOTE.match(el.text or "")
            if hit:
                deps.append(Dep(hit.group(2), hit.group(3), hit.group(1), hit.group(4) or ""))
        elif isinstance(el.tag, str) and el.tag.endswith("depend"):
            deps.append(Dep(el.tag, (el.text or "").strip()))
    return deps


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def read_pins(text: str) -> dict:
    """normalised name -> version of every ``name==version`` line of a requirements file."""
    pins = {}
    for line in text.splitlines():
        hit = re.match(r"\s*([A-Za-z0-9][A-Za-z0-9_.\-]*)\s*==\s*([^\s;#]+)", line)
        if hit:
            pins[_norm(hit.group(1))] = hit.group(2)
    return pins


# ------------------------------------------------------------------------------------------------ checking
def check(found: dict, deps: list, table: dict = DEPS) -> list:
    """One line per problem: an import that package.xml (or the table) does not know, a table row without a
    package.xml entry or without a use, a stale (or duplicated) package.xml entry."""
    bad = []
    declared = {}
    for d in deps:
        if not d.key:
            bad.append(f"package.xml: an empty <{d.tag}>")
        elif d.key in declared:
            bad.append(f"package.xml: {d} is declared twice (also as {declared[d.key]})")
        else:
            declared[d.key] = d
    needed = {scope: set() for scope in SCOPES}
    for scope, names in sorted(found.items()):
        for name, where in sorted(names.items()):
            more = f" (and {len(where) - 1} more)" if len(where) > 1 else ""
            if name not in table:
                bad.append(f"{where[0]}{more}: imports {name}, which package.xml does not declare: add its rosdep key "
                           f"(or a pip-only note) to package.xml and the pair to DEPS in test/test_package_xml.py")
                continue
            key = table[name][0]
            needed[scope].add(key)
            d = declared.get(key)
            if d is None:
                bad.append(f"{where[0]}{more}: imports {name}, but package.xml has no <{SCOPES[scope][0]}>{key}"
                           f"</{SCOPES[scope][0]}>")
            elif d.tag not in SCOPES[scope]:
                bad.append(f"{where[0]}{more}: imports {name}, but package.xml declares it as {d}, not as one of "
                           f"{', '.join(SCOPES[scope])}")
    used = {name for names in found.values() for name in names}
    for name, (key, _) in sorted(table.items()):
        if key not in declared:
            bad.append(f"DEPS[{name!r}] = {key!r}: package.xml declares no {key}")
        if name not in used:
            bad.append(f"DEPS[{name!r}]: nothing imports {name} (a stale row)")
    for d in declared.values():
        wanted = {EXEC: needed["hexapod_ros"], BUILD: needed["setup.py"],
                  "depend": needed["hexapod_ros"] | needed["setup.py"]}.get(d.tag)
        if d.tag == TEST:
            if d.key not in needed["test"]:
                bad.append(f"package.xml: {d}: nothing in test/ imports it (stale)")
            elif d.key in needed["hexapod_ros"]:
                bad.append(f"package.xml: {d}: hexapod_ros/ imports it too: make it an exec_depend")
        elif wanted is None:
            bad.append(f"package.xml: {d}: a kind of dependency this check does not know")
        elif d.key not in wanted:
            also = " (only test/ imports it: make it a test_depend)" if d.key in needed["test"] else " (stale)"
            bad.append(f"package.xml: {d}: nothing in {'setup.py' if d.tag == BUILD else 'hexapod_ros/'} imports it"
                       f"{also}")
    return bad


def check_pins(deps: list, pins: dict, table: dict = DEPS) -> list:
    """One line per pip package of the table that requirements.txt does not pin, and per note of package.xml whose
    version is not the pin (a pip-only note must name one)."""
    bad = [f"DEPS[{name!r}]: requirements.txt pins no {pip}==VERSION" for name, (_, pip) in sorted(table.items())
           if pip and _norm(pip) not in pins]
    for d in deps:
        if d.note == "pip-only" and not d.version:
            bad.append(f"package.xml: {d}: a pip-only note names its pinned version (NAME==VERSION)")
        pinned = pins.get(_norm(d.key))
        if d.version and pinned != d.version:
            bad.append(f"package.xml: {d}, but requirements.txt "
                       + (f"pins {d.key}=={pinned}" if pinned else f"does not pin {d.key}"))
    return bad


def _report(bad: list) -> str:
    return "\n" + "\n".join(bad)


# ------------------------------------------------------------------------------------------------ the repository
FOUND = scan()
DECLARED = read_package_xml(PACKAGE_XML.read_text())
PINS = read_pins(REQUIREMENTS.read_text())


def test_the_tree_and_package_xml_are_read():
    assert {"numpy", "rclpy", "hexapod_msgs"} <= set(FOUND["hexapod_ros"]) and "pytest" in FOUND["test"]
    assert ET.parse(PACKAGE_XML).getroot().get("format") == "3"
    assert Dep(EXEC, "capytaine", "pip-only", "3.0.0") in DECLARED and Dep(TEST, "python3-pytest") in DECLARED
    assert PINS["numpy"] and PINS["pyyaml"]


def test_package_xml_is_a_valid_format_3_manifest():
    pkg = parse_package(str(PACKAGE_XML))       # what colcon, rosdep and bloom read it with
    pkg.validate()
    assert pkg.package_format == 3 and pkg.name == "hexapod_ros"
    assert {d.name for d in pkg.exec_depends} == {d.key for d in DECLARED if d.tag == EXEC and not d.note}


def test_package_xml_declares_every_import_and_nothing_more():
    bad = check(FOUND, DECLARED, DEPS)
    assert not bad, _report(bad)


def test_every_pip_package_is_pinned_as_package_xml_says():
    bad = check_pins(DECLARED, PINS)
    assert not bad, _report(bad)


# ------------------------------------------------------------------------------------------------ the checker
XML = """<?xml version="1.0"?>
<package format="3"><name>p</name>
  <exec_depend>python3-numpy</exec_depend>
  %s
  <!-- pip-only exec_depend capytaine==3.0.0: no rosdep key -->
  <test_depend>python3-pytest</test_depend>
</package>"""
TABLE = {"numpy": ("python3-numpy", "numpy"), "capytaine": ("capytaine", "capytaine"),
         "pytest": ("python3-pytest", "pytest")}
SRC = "import numpy as np\n\ndef f():\n    try:\n        import capytaine.bem\n    except ImportError:\n        pass\n"


def _found(runtime: str, tests: str = "import pytest\n") -> dict:
    def names(src, rel):
        out = {}
        for name, line in imports(src, rel):
            if name not in sys.stdlib_module_names and name != "hexapod_ros":
                out.setdefault(name, []).append(f"{rel}:{line}")
        return out
    return {"hexapod_ros": names(runtime, "hexapod_ros/m.py"), "test": names(tests, "test/t.py"), "setup.py": {}}


def test_imports_finds_them_in_functions_and_try_blocks_and_skips_relative_ones():
    src = SRC + "from . import sibling\nfrom .x import y\nimport os.path\nfrom a.b import c\n"
    assert sorted(imports(src)) == [("a", 11), ("capytaine", 5), ("numpy", 1), ("os", 10)]
    assert imports('T = "hexapod_msgs/msg/SampleBlock"\nU = "not/a/Type"', contract=True) == [("hexapod_msgs", 1)]
    assert imports('pytest.importorskip("cv2.aruco")') == [("cv2", 1)]


def test_a_consistent_synthetic_package_passes():
    deps = read_package_xml(XML % "")
    assert check(_found(SRC), deps, TABLE) == []
    assert check_pins(deps, {"numpy": "2", "capytaine": "3.0.0", "pytest": "9"}, TABLE) == []


def test_an_unknown_import_is_reported():
    bad = check(_found(SRC + "import frobnicate\n"), read_package_xml(XML % ""), TABLE)
    assert bad == ["hexapod_ros/m.py:8: imports frobnicate, which package.xml does not declare: add its rosdep key "
                   "(or a pip-only note) to package.xml and the pair to DEPS in test/test_package_xml.py"]


@pytest.mark.parametrize("src, tests, extra, table, expected", [
    # a known import whose key package.xml lacks
    (SRC + "import scipy\n", "import pytest\n", "", {**TABLE, "scipy": ("python3-scipy", "scipy")},
     ["hexapod_ros/m.py:8: imports scipy, but package.xml has no <exec_depend>python3-scipy</exec_depend>",
      "DEPS['scipy'] = 'python3-scipy': package.xml declares no python3-scipy"]),
    # a stale entry
    (SRC, "import pytest\n", "<exec_depend>python3-tqdm</exec_depend>", TABLE,
     ["package.xml: <exec_depend>python3-tqdm</exec_depend>: nothing in hexapod_ros/ imports it (stale)"]),
    # a test-only package declared for run time
    (SRC, "import pytest\nimport hypothesis\n", "<exec_depend>python3-hypothesis</exec_depend>",
     {**TABLE, "hypothesis": ("python3-hypothesis", "hypothesis")},
     ["package.xml: <exec_depend>python3-hypothesis</exec_depend>: nothing in hexapod_ros/ imports it (only test/ "
      "imports it: make it a test_depend)"]),
    # the runtime imports a test_depend (and no longer capytaine)
    ("import numpy\nimport pytest\n", "import pytest\n", "", TABLE,
     ["hexapod_ros/m.py:2: imports pytest, but package.xml declares it as <test_depend>python3-pytest</test_depend>,"
      " not as one of exec_depend, depend",
      "DEPS['capytaine']: nothing imports capytaine (a stale row)",
      "package.xml: pip-only exec_depend capytaine==3.0.0: nothing in hexapod_ros/ imports it (stale)",
      "package.xml: <test_depend>python3-pytest</test_depend>: hexapod_ros/ imports it too: make it an exec_depend"]),
    # an entry twice
    (SRC, "import pytest\n", "<exec_depend>python3-numpy</exec_depend>", TABLE,
     ["package.xml: <exec_depend>python3-numpy</exec_depend> is declared twice (also as <exec_depend>python3-numpy"
      "</exec_depend>)"]),
    # a table row nothing imports
    (SRC, "import pytest\n", "<exec_depend>python3-yaml</exec_depend>", {**TABLE, "yaml": ("python3-yaml", "PyYAML")},
     ["DEPS['yaml']: nothing imports yaml (a stale row)",
      "package.xml: <exec_depend>python3-yaml</exec_depend>: nothing in hexapod_ros/ imports it (stale)"]),
])
def test_the_checker_reports(src, tests, extra, table, expected):
    assert check(_found(src, tests), read_package_xml(XML % extra), table) == expected


@pytest.mark.parametrize("pins, expected", [
    ({"numpy": "2", "pytest": "9"}, ["DEPS['capytaine']: requirements.txt pins no capytaine==VERSION",
                                     "package.xml: pip-only exec_depend capytaine==3.0.0, but requirements.txt does "
                                     "not pin capytaine"]),
    ({"numpy": "2", "pytest": "9", "capytaine": "2.9"},
     ["package.xml: pip-only exec_depend capytaine==3.0.0, but requirements.txt pins capytaine==2.9"]),
])
def test_the_checker_reports_pins(pins, expected):
    assert check_pins(read_package_xml(XML % ""), pins, TABLE) == expected


def test_a_pip_only_note_without_a_version_is_reported():
    xml = XML.replace("capytaine==3.0.0", "capytaine")
    assert check_pins(read_package_xml(xml), {"numpy": "2", "pytest": "9", "capytaine": "3.0.0"}, TABLE) == [
        "package.xml: pip-only exec_depend capytaine: a pip-only note names its pinned version (NAME==VERSION)"]


def test_read_pins_normalises_names():
    pins = read_pins("# c\nPyYAML==6.0.4\nruamel.yaml==0.19.1  # x\nnidaqmx==1.7.0                # y\nfoo>=1\n")
    assert pins == {"pyyaml": "6.0.4", "ruamel-yaml": "0.19.1", "nidaqmx": "1.7.0"}
