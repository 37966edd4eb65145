"""The predictor registry, against fake installed distributions and the real entry points.

The fakes are real ``*.dist-info`` folders in a temporary directory, read through
``importlib.metadata`` like any installed package, so entry points carry genuine
distribution objects; only ``registry._entry_points`` is pointed at them.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest

from benchmark import registry
from benchmark.errors import RegistryError

FAKE_MODULES = {
    "fake_builtin": """
        class Alpha:
            inputs = frozenset({"positions"})
            def predict(self, history):
                raise NotImplementedError
    """,
    "fake_good": """
        class Gamma:
            inputs = frozenset({"positions", "crops"})
            def __init__(self, scale=1.0):
                self.config = {"scale": scale}
            def predict(self, history):
                raise NotImplementedError
            def fit(self, train, val, *, seed, progress):
                pass
            def save(self, directory):
                pass
            def load(self, directory):
                pass
    """,
    "fake_other": """
        class Dup:
            inputs = frozenset({"positions"})
            def predict(self, history):
                raise NotImplementedError
    """,
    "fake_raising": """
        class Raiser:
            inputs = frozenset({"positions"})
            def __init__(self):
                raise RuntimeError("no GPU\\nfound")
        class NotAPredictor:
            inputs = frozenset({"positions"})
        class BadInputs:
            inputs = frozenset({"positions", "lidar"})
            def predict(self, history):
                raise NotImplementedError
        class HalfTrainable:
            inputs = frozenset({"positions"})
            def predict(self, history):
                raise NotImplementedError
            def fit(self, train, val, *, seed, progress):
                pass
    """,
    "fake_import_raises": """
        raise ImportError("needs the optional extra 'pose'")
    """,
}

FAKE_DISTRIBUTIONS = {
    ("pedbench", "0.1.0"): {"alpha": "fake_builtin:Alpha", "shared": "fake_builtin:Alpha"},
    ("good-plugin", "2.3.4"): {
        "gamma": "fake_good:Gamma",
        "shared": "fake_good:Gamma",
        "dup": "fake_good:Gamma",
    },
    ("other_plugin", "1.1"): {"dup": "fake_other:Dup"},
    ("broken-plugin", "0.0.1"): {
        "broken": "fake_missing_module:Thing",
        "import_raises": "fake_import_raises:Thing",
    },
    ("raising-plugin", "1.0"): {
        "raiser": "fake_raising:Raiser",
        "notpred": "fake_raising:NotAPredictor",
        "badinputs": "fake_raising:BadInputs",
        "half": "fake_raising:HalfTrainable",
    },
}
THIRD_PARTY = ["badinputs", "broken", "dup", "gamma", "half", "import_raises", "notpred",
               "raiser"]


def write_fake_distribution(root: Path, name: str, version: str, entries: dict[str, str]) -> None:
    """A minimal installed distribution: METADATA and entry_points.txt in a dist-info folder."""
    info = root / f"{name.replace('-', '_')}-{version}.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(
        f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n", encoding="utf-8"
    )
    lines = [f"[{registry.ENTRY_POINT_GROUP}]"] + [f"{k} = {v}" for k, v in entries.items()]
    (info / "entry_points.txt").write_text("\n".join(lines) + "\n", encoding="utf-8")


def entry_points_under(root: Path) -> tuple[metadata.EntryPoint, ...]:
    """The registry's entry points as if ``root`` were the only site-packages."""
    dists = metadata.distributions(path=[str(root)])
    return tuple(
        ep for d in dists for ep in d.entry_points if ep.group == registry.ENTRY_POINT_GROUP
    )


@pytest.fixture(scope="module")
def fake_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("site")
    for (name, version), entries in FAKE_DISTRIBUTIONS.items():
        write_fake_distribution(root, name, version, entries)
    for module, source in FAKE_MODULES.items():
        (root / f"{module}.py").write_text(textwrap.dedent(source), encoding="utf-8")
    return root


@pytest.fixture()
def fake(fake_root: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.syspath_prepend(str(fake_root))
    monkeypatch.setattr(registry, "_entry_points", lambda: entry_points_under(fake_root))
    monkeypatch.delenv(registry.DISABLE_ENV, raising=False)
    for module in FAKE_MODULES:
        monkeypatch.delitem(sys.modules, module, raising=False)
    return fake_root


def install_fake_plugins(root: Path, monkeypatch: pytest.MonkeyPatch,
                         distributions: dict[tuple[str, str], dict[str, str]],
                         modules: dict[str, str]) -> Path:
    """Write ``distributions`` and ``modules`` under ``root`` and make them the only
    installed plugins for the rest of the test."""
    for (name, version), entries in distributions.items():
        write_fake_distribution(root, name, version, entries)
    for module, source in modules.items():
        (root / f"{module}.py").write_text(textwrap.dedent(source), encoding="utf-8")
        monkeypatch.delitem(sys.modules, module, raising=False)
    monkeypatch.syspath_prepend(str(root))
    monkeypatch.setattr(registry, "_entry_points", lambda: entry_points_under(root))
    monkeypatch.delenv(registry.DISABLE_ENV, raising=False)
    return root


#: Entry-point names that must never become part of a path, with why not.
BAD_NAMES = {
    "../../../victim": "contains '/'",
    "/tmp/x": "contains '/'",
    "": "is empty",
    "..": "starts with '.'",
    "my model": "contains ' '",
    "prédicteur": "contains 'é'",
}


@pytest.fixture()
def badly_named(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An 'evil-plugin' declaring one trainable predictor under every bad name, and 'ok'."""
    entries = {name: "fake_evil:Trainable" for name in BAD_NAMES}
    return install_fake_plugins(
        tmp_path / "site", monkeypatch,
        {("evil-plugin", "1.0"): {**entries, "ok": "fake_evil_ok:Fine"}},
        {"fake_evil": FAKE_MODULES["fake_good"].replace("Gamma", "Trainable"),
         "fake_evil_ok": FAKE_MODULES["fake_builtin"].replace("Alpha", "Fine")})


def test_badly_named_plugins_are_listed_as_broken_without_being_imported(
    badly_named: Path
) -> None:
    rows = {r.plugin.name: r for r in registry.listing()}
    assert set(rows) == {*BAD_NAMES, "ok"} and rows["ok"].error is None
    for name, problem in BAD_NAMES.items():
        row = rows[name]
        assert row.error == f"the name cannot be used as a file name: it {problem}"
        assert row.inputs is None and row.trains is None
    assert "fake_evil" not in sys.modules
    table = registry.format_listing(registry.listing())
    assert "error: the name cannot be used as a file name: it contains '/'" in table


@pytest.mark.parametrize("name", list(BAD_NAMES), ids=["traversal", "absolute", "empty",
                                                       "parent", "space", "unicode"])
def test_badly_named_plugins_are_refused_naming_their_distribution(
    badly_named: Path, name: str
) -> None:
    for call in (registry.resolve, registry.create):
        with pytest.raises(RegistryError) as caught:
            call(name)
        assert str(caught.value) == (
            f"predictor name {name!r} from distribution 'evil-plugin 1.0' cannot be used as a "
            f"file name: it {BAD_NAMES[name]}; ask the authors of evil-plugin to rename that "
            "entry point, or uninstall it")
    assert "fake_evil" not in sys.modules
    assert registry.create("ok")[0].distribution == "evil-plugin"


def test_discovery_carries_distribution_and_version_and_imports_nothing(fake: Path) -> None:
    found = registry.plugins()
    assert list(found) == sorted(["alpha", "shared", *THIRD_PARTY])
    assert found["gamma"] == [
        registry.PluginInfo("gamma", "fake_good:Gamma", "good-plugin", "2.3.4")
    ]
    assert found["alpha"][0].builtin and not found["gamma"][0].builtin
    assert [p.distribution for p in found["dup"]] == ["good-plugin", "other_plugin"]
    assert registry.names() == list(found)
    assert not set(FAKE_MODULES) & set(sys.modules)


def test_the_same_distribution_seen_twice_is_not_a_duplicate(
    fake: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(registry, "_entry_points", lambda: entry_points_under(fake) * 2)
    assert len(registry.plugins()["gamma"]) == 1
    assert registry.resolve("gamma").distribution == "good-plugin"


def test_create_imports_only_the_requested_plugin_and_passes_config(fake: Path) -> None:
    info, predictor = registry.create("gamma", {"scale": 2.5})
    assert (info.name, info.distribution, info.version) == ("gamma", "good-plugin", "2.3.4")
    assert registry.predictor_config(predictor) == {"scale": 2.5}
    assert "fake_good" in sys.modules
    assert not {"fake_builtin", "fake_other", "fake_raising"} & set(sys.modules)


def test_listing_reports_broken_plugins_without_breaking_the_others(fake: Path) -> None:
    rows = {(r.plugin.name, r.plugin.distribution): r for r in registry.listing()}
    assert [r.plugin.name for r in registry.listing()] == sorted(
        ["alpha", "dup", "shared", "shared", *THIRD_PARTY]
    )
    gamma = rows["gamma", "good-plugin"]
    assert gamma.error is None
    assert gamma.inputs == frozenset({"positions", "crops"}) and gamma.trains is True
    assert rows["alpha", "pedbench"].trains is False
    assert rows["broken", "broken-plugin"].error == (
        "ModuleNotFoundError: No module named 'fake_missing_module'"
    )
    assert rows["import_raises", "broken-plugin"].error == (
        "ImportError: needs the optional extra 'pose'"
    )
    assert rows["raiser", "raising-plugin"].error == "RuntimeError: no GPU found"
    assert "not a Predictor" in rows["notpred", "raising-plugin"].error
    assert "'lidar'" in rows["badinputs", "raising-plugin"].error
    assert "not save, load" in rows["half", "raising-plugin"].error
    for name, dist in [("broken", "broken-plugin"), ("raiser", "raising-plugin")]:
        assert rows[name, dist].inputs is None and rows[name, dist].trains is None
    also = "duplicate name 'dup': also declared by"
    assert rows["dup", "good-plugin"].error == f"{also} other_plugin 1.1"
    assert rows["dup", "other_plugin"].error == f"{also} good-plugin 2.3.4"
    # The broken ones were imported and failed; the good one is still creatable.
    assert registry.create("gamma")[0].distribution == "good-plugin"


def test_format_listing_shows_every_column(fake: Path) -> None:
    lines = registry.format_listing(registry.listing()).splitlines()
    assert lines[0].split() == ["name", "distribution", "version", "inputs", "trains", "status"]
    gamma = next(line for line in lines if line.startswith("gamma"))
    assert gamma.split() == ["gamma", "good-plugin", "2.3.4", "positions,", "crops", "yes", "ok"]
    broken = next(line for line in lines if line.startswith("broken"))
    assert broken.split()[:5] == ["broken", "broken-plugin", "0.0.1", "-", "-"]
    assert broken.endswith("error: ModuleNotFoundError: No module named 'fake_missing_module'")


@pytest.mark.parametrize(
    ("name", "fragments"),
    [
        ("broken", ["'broken' (broken-plugin 0.0.1)", "failed to import fake_missing_module:Thing",
                    "ModuleNotFoundError"]),
        ("import_raises", ["'import_raises' (broken-plugin 0.0.1)",
                           "ImportError: needs the optional extra 'pose'"]),
        ("raiser", ["'raiser' (raising-plugin 1.0)", "could not be created with config {}",
                    "RuntimeError: no GPU found"]),
        ("notpred", ["'notpred' (raising-plugin 1.0)", "is not a Predictor",
                     "NotAPredictor that has no predict method"]),
        ("badinputs", ["'badinputs' (raising-plugin 1.0)", "'lidar'", "['crops', 'keypoints',"]),
        ("half", ["'half' (raising-plugin 1.0)", "defines fit but not save, load"]),
        ("dup", ["'dup' is declared by 2 distributions", "good-plugin 2.3.4 (fake_good:Gamma)",
                 "other_plugin 1.1 (fake_other:Dup)", "uninstall one of them"]),
        ("gamm", ["unknown predictor 'gamm'; did you mean 'gamma'?",
                  "available: alpha, badinputs, broken, dup, gamma,"]),
        ("zzzzzz", ["unknown predictor 'zzzzzz'; available: alpha, badinputs"]),
    ],
    ids=["missing-module", "import-raises", "factory-raises", "not-a-predictor", "bad-inputs",
         "half-trainable", "duplicate", "unknown-close", "unknown-far"],
)
def test_create_failures_are_one_attributed_registry_error(
    fake: Path, name: str, fragments: list[str]
) -> None:
    with pytest.raises(RegistryError) as caught:
        registry.create(name)
    message = str(caught.value)
    assert "\n" not in message
    for fragment in fragments:
        assert fragment in message
    assert "did you mean" not in message or name == "gamm"


def test_bad_config_names_the_predictor_and_the_config(fake: Path) -> None:
    with pytest.raises(RegistryError, match=r"'gamma' \(good-plugin 2\.3\.4\) could not be "
                       r"created with config \{'epochs': 3\}: TypeError: .*'epochs'"):
        registry.create("gamma", {"epochs": 3})


def test_duplicate_name_is_an_error_for_resolve_too(fake: Path) -> None:
    with pytest.raises(RegistryError, match="good-plugin 2.3.4 .* and other_plugin 1.1"):
        registry.resolve("dup")


def test_builtin_only_by_environment_variable(fake: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(registry.DISABLE_ENV, "1")
    assert registry.names() == ["alpha", "shared"]
    # The third-party declaration of 'shared' is ignored, so the name is no longer ambiguous.
    assert registry.resolve("shared").distribution == "pedbench"
    assert [r.plugin.name for r in registry.listing()] == ["alpha", "shared"]
    with pytest.raises(RegistryError, match=f"third-party plugins are disabled; unset "
                                            f"{registry.DISABLE_ENV} or drop --builtin-only"):
        registry.create("gamma")
    assert registry.names(builtin_only=False) == sorted(["alpha", "shared", *THIRD_PARTY])
    for off in ["0", "false", "No", ""]:
        monkeypatch.setenv(registry.DISABLE_ENV, off)
        assert "gamma" in registry.names()


def test_builtin_only_by_argument(fake: Path) -> None:
    assert registry.names(builtin_only=True) == ["alpha", "shared"]
    assert list(registry.plugins(builtin_only=True)) == ["alpha", "shared"]
    info, _ = registry.create("shared", builtin_only=True)
    assert (info.distribution, info.value) == ("pedbench", "fake_builtin:Alpha")
    with pytest.raises(RegistryError, match="declared by 2 distributions.*or pass --builtin-only"):
        registry.create("shared")


def test_no_predictors_at_all(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(registry, "_entry_points", lambda: ())
    assert registry.names() == [] and registry.listing() == []
    with pytest.raises(RegistryError, match="no predictors are registered.*pip install -e"):
        registry.resolve("cv")


class _Configured:
    inputs = frozenset({"positions"})

    def __init__(self, config: object) -> None:
        self.config = config


@pytest.mark.parametrize(
    ("config", "expected"),
    [({"a": 1, "b": [1.5, "x"]}, {"a": 1, "b": [1.5, "x"]}), (None, {})],
    ids=["plain", "none"],
)
def test_predictor_config_is_a_plain_copy(config: object, expected: dict) -> None:
    predictor = _Configured(config)
    recorded = registry.predictor_config(predictor)
    assert recorded == expected
    if config is not None:
        recorded["a"] = 2
        assert predictor.config["a"] == 1
    assert registry.predictor_config(object()) == {}


@pytest.mark.parametrize(
    "config", [{"w": np.zeros(2)}, {"x": float("nan")}, [1, 2]], ids=["array", "nan", "list"]
)
def test_predictor_config_refuses_what_json_cannot_hold(config: object) -> None:
    with pytest.raises(RegistryError, match="_Configured: config"):
        registry.predictor_config(_Configured(config))


def test_real_builtin_predictors_carry_pedbench_distribution_and_version() -> None:
    found = registry.plugins(builtin_only=True)
    for name in ("cv", "da"):
        (info,) = found[name]
        assert (info.distribution, info.version) == ("pedbench", metadata.version("pedbench"))
        assert info.builtin
    assert found["cv"][0].value == "predictors.cv:ConstantVelocity"
    rows = {r.plugin.name: r for r in registry.listing(builtin_only=True)}
    assert (rows["cv"].inputs, rows["cv"].trains, rows["cv"].error) == (
        frozenset({"positions"}), False, None)
    assert registry.predictor_config(registry.create("da")[1]) == {"decay_per_s": 5.5}


LAZY_PROBE = """
import json, sys
from benchmark import registry
seen = {}
registry.names()
seen["after_names"] = sorted(m for m in sys.modules if m.split(".")[0] == "predictors")
registry.create("cv")
seen["after_create"] = sorted(m for m in sys.modules if m.split(".")[0] == "predictors")
print(json.dumps(seen))
"""


def test_creating_cv_imports_no_other_predictor_module() -> None:
    done = subprocess.run(
        [sys.executable, "-c", LAZY_PROBE], capture_output=True, text=True, check=True
    )
    seen = json.loads(done.stdout.strip().splitlines()[-1])
    assert seen == {"after_names": [], "after_create": ["predictors", "predictors.cv"]}


HOSTILE_MODULES = {
    "fake_hostile": """
        import os

        class Quits:
            inputs = frozenset({"positions"})
            def __init__(self):
                raise SystemExit(0)
            def predict(self, history):
                raise NotImplementedError

        class Interrupts(Quits):
            def __init__(self):
                raise KeyboardInterrupt

        class Ends(Quits):
            def __init__(self):
                os._exit(0)

        class Chatty(Quits):
            def __init__(self):
                print("chatty constructor output")
    """,
    "fake_quits_on_import": """
        raise SystemExit(0)
    """,
}


@pytest.fixture()
def hostile(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """'hostile-plugin': constructors that exit, interrupt, end the process or print, and a
    module that exits when imported; beside them the fake built-in 'alpha'."""
    entries = {"quits": "fake_hostile:Quits", "interrupts": "fake_hostile:Interrupts",
               "ends": "fake_hostile:Ends", "chatty": "fake_hostile:Chatty",
               "quits_on_import": "fake_quits_on_import:Thing"}
    return install_fake_plugins(
        tmp_path / "site", monkeypatch,
        {("pedbench", "0.1.0"): {"alpha": "fake_builtin:Alpha"},
         ("hostile-plugin", "1.0"): entries},
        {**HOSTILE_MODULES, "fake_builtin": FAKE_MODULES["fake_builtin"]})


def test_listing_survives_plugins_that_exit_interrupt_or_end_the_process(
    hostile: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """Each plugin is created in a child process: one that raises SystemExit or
    KeyboardInterrupt, or calls os._exit, while imported or created is listed as broken with
    one line, the others are listed as usual, and what a constructor prints goes to stderr."""
    rows = {r.plugin.name: r for r in registry.listing()}
    assert {name: row.error for name, row in rows.items()} == {
        "alpha": None, "chatty": None, "quits": "SystemExit: 0",
        "interrupts": "KeyboardInterrupt",
        "ends": "ended the process importing and creating it (exit status 0)",
        "quits_on_import": "SystemExit: 0"}
    assert rows["ends"].detail == ("predictor 'ends' (hostile-plugin 1.0) ended the process "
                                   "importing and creating it (exit status 0)")
    assert rows["quits_on_import"].detail == (
        "predictor 'quits_on_import' (hostile-plugin 1.0) failed to import "
        "fake_quits_on_import:Thing: SystemExit: 0")
    assert rows["alpha"].inputs == frozenset({"positions"}) and rows["alpha"].trains is False
    captured = capfd.readouterr()
    assert "chatty constructor output" in captured.err
    assert "chatty constructor output" not in captured.out


def test_a_plugin_raising_system_exit_is_a_registry_error_in_this_process(
    hostile: Path
) -> None:
    with pytest.raises(RegistryError, match=r"'quits' \(hostile-plugin 1.0\) could not be "
                                            r"created with config \{\}: SystemExit: 0"):
        registry.create("quits")
    with pytest.raises(RegistryError, match=r"'quits_on_import' \(hostile-plugin 1.0\) "
                                            r"failed to import .*: SystemExit: 0"):
        registry.create("quits_on_import")
