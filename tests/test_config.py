import pytest
import yaml

from a2do_slam.config import Config, dump_config, load_config
from a2do_slam.errors import ConfigError


def test_defaults_and_overrides(tmp_path):
    cfg_file = tmp_path / "c.yaml"
    cfg_file.write_text("evaluation:\n  align: sim3\n")
    cfg = load_config(cfg_file, ["evaluation.rpe_delta_m=50", "dataset.max_frames=20"])
    assert cfg.evaluation.align == "sim3"
    assert cfg.evaluation.rpe_delta_m == 50.0
    assert cfg.dataset.max_frames == 20
    assert load_config().evaluation.align == "se3"


def test_dump_round_trips(tmp_path):
    cfg = load_config(None, ["evaluation.align=none"])
    path = tmp_path / "resolved.yaml"
    path.write_text(dump_config(cfg))
    assert load_config(path) == cfg
    assert isinstance(cfg, Config)


def test_unknown_key_is_named(tmp_path):
    cfg_file = tmp_path / "typo.yaml"
    cfg_file.write_text("evaluation:\n  algin: sim3\n")
    with pytest.raises(ConfigError, match=r"typo.yaml: unknown config key 'evaluation.algin'"):
        load_config(cfg_file)
    with pytest.raises(ConfigError, match=r"unknown config key 'nonsense'$"):
        load_config(None, ["nonsense.value=1"])


def test_unknown_key_names_the_keys_spelled_like_it():
    with pytest.raises(ConfigError, match=r"'dataset.calib' \(did you mean 'dataset.calib_file'\?\)$"):
        load_config(None, ["dataset.calib=calib.txt"])
    with pytest.raises(ConfigError, match=r"'smoothr' \(did you mean 'smoother'\?\)$"):
        load_config(None, ["smoothr.window=3"])
    with pytest.raises(ConfigError, match=r"unknown config key 'run.xyzzy'$"):
        load_config(None, ["run.xyzzy=1"])


def test_bad_value_and_bad_yaml(tmp_path):
    with pytest.raises(ConfigError, match=r"invalid value for 'evaluation.align'"):
        load_config(None, ["evaluation.align=sideways"])
    bad = tmp_path / "bad.yaml"
    bad.write_text("evaluation: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(bad)
    with pytest.raises(ConfigError, match="config file not found"):
        load_config(tmp_path / "absent.yaml")


def test_the_gyro_bias_window_is_seconds_or_auto():
    assert load_config().dataset.gyro_bias_at_rest_s == "auto"
    assert load_config(None, ["dataset.gyro_bias_at_rest_s=2"]).dataset.gyro_bias_at_rest_s == 2.0
    for bad in ("-1", "soon", "true", ".nan"):
        with pytest.raises(ConfigError, match=r"invalid value for 'dataset.gyro_bias_at_rest_s': Value error, seconds >= 0 or auto, not "):
            load_config(None, [f"dataset.gyro_bias_at_rest_s={bad}"])


def test_shipped_default_yaml_is_the_defaults():
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "configs" / "default.yaml"
    assert load_config(path) == Config()
    # and it lists every key, as the README says
    listed = yaml.safe_load(path.read_text())
    for section, values in Config().model_dump(mode="json").items():
        if isinstance(values, dict):
            assert sorted(listed[section]) == sorted(values), section


def test_every_shipped_config_loads_and_names_drives_its_suites_render():
    from pathlib import Path

    from a2do_slam.simulation.scenarios import SUITES

    configs = sorted((Path(__file__).resolve().parents[1] / "configs").glob("*.yaml"))
    assert len(configs) > 5
    for path in configs:
        training = load_config(path).training
        for drive in map(Path, training.train_sequences + training.val_sequences):
            # data/sim/<suite>/<scenario>, as `a2do-slam simulate --suite <suite> --out data/sim/<suite>` writes it
            assert drive.parts[:2] == ("data", "sim"), (path.name, str(drive))
            assert drive.name in SUITES.get(drive.parent.name, []), (path.name, str(drive))
