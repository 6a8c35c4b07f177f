"""Packaging checks: package.xml is a valid ROS package manifest, the package
builds with colcon as ament_python, and a plain wheel carries the share/ files.

These run without ROS: catkin_pkg and colcon come from requirements-test.txt.
"""
import fnmatch
import importlib.util
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PKG = 'vla_biped'

# Never copied into a scratch workspace: local environments and build outputs.
_IGNORE = ('.git', '.venv', 'venv', 'build', 'install', 'log', 'out', 'runs',
           '__pycache__', '.pytest_cache', '*.egg-info', '*.pyc', '*.nbi', '*.nbc')


def _have(module):
    return importlib.util.find_spec(module) is not None


def _source_files():
    """Relative paths of the repository's files: tracked plus untracked-not-ignored.

    None if this is not a git checkout (or git is missing).
    """
    try:
        out = subprocess.run(
            ['git', 'ls-files', '-z', '--cached', '--others', '--exclude-standard'],
            cwd=REPO, check=True, capture_output=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    rels = [p for p in out.decode().split('\0') if p]
    return [p for p in rels if (REPO / p).is_file()]  # drop deleted-but-tracked files


def _copy_source(dest: Path) -> Path:
    """Copy the package sources into ``dest`` (a fresh directory)."""
    rels = _source_files()
    if rels is None:
        shutil.copytree(REPO, dest, ignore=shutil.ignore_patterns(*_IGNORE))
        return dest
    for rel in rels:
        if any(fnmatch.fnmatch(part, pat) for part in Path(rel).parts for pat in _IGNORE):
            continue
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / rel, target)
    return dest


def _clean_env(tmp_path: Path) -> dict:
    env = dict(os.environ)
    for var in ('AMENT_PREFIX_PATH', 'COLCON_PREFIX_PATH', 'CMAKE_PREFIX_PATH',
                'PYTHONPATH', 'COLCON_DEFAULTS_FILE'):
        env.pop(var, None)
    env['COLCON_HOME'] = str(tmp_path / 'colcon_home')  # ignore any ~/.colcon defaults
    env['PYTHONDONTWRITEBYTECODE'] = '1'
    return env


# --------------------------------------------------------------------------- package.xml

def test_package_xml_parses_and_validates():
    catkin_pkg_package = pytest.importorskip('catkin_pkg.package')
    warnings = []
    # parse_package validates the manifest (raises InvalidPackage on errors).
    pkg = catkin_pkg_package.parse_package(str(REPO / 'package.xml'), warnings=warnings)
    pkg.validate(warnings=warnings)
    assert warnings == [], warnings
    assert pkg.name == PKG
    assert pkg.package_format == 3
    assert pkg.version == '0.1.0'
    assert pkg.get_build_type() == 'ament_python'
    assert pkg.licenses and pkg.licenses[0] in ('BSD-3-Clause', 'Apache-2.0')
    assert pkg.maintainers and pkg.maintainers[0].email.endswith('example.com')
    exec_deps = {d.name for d in pkg.exec_depends}
    for dep in ('rclpy', 'std_msgs', 'sensor_msgs', 'geometry_msgs', 'tf2_msgs',
                'rosgraph_msgs', 'robot_state_publisher', 'launch', 'launch_ros',
                'ros2bag', 'rosbag2_storage_mcap', 'python3-numpy', 'python3-yaml',
                'python3-matplotlib', 'python3-numba'):
        assert dep in exec_deps, dep
    assert 'python3-pytest' in {d.name for d in pkg.test_depends}


def test_package_xml_version_matches_setup_py():
    """setup.py and package.xml must not drift apart."""
    out = subprocess.run([sys.executable, 'setup.py', '--name', '--version'],
                         cwd=REPO, check=True, capture_output=True, text=True).stdout
    lines = [ln.strip() for ln in out.splitlines() if ln.strip()]
    assert lines[-2:] == [PKG, '0.1.0'], out


# --------------------------------------------------------------------------- wheel

def test_wheel_contains_share_files_and_entry_point(tmp_path):
    """A plain (non-editable) install carries package.xml, config and the CLI."""
    if not _have('setuptools') or not (_have('wheel') or _have('setuptools.command.bdist_wheel')):
        pytest.skip('setuptools/wheel not available for an offline wheel build')
    src = _copy_source(tmp_path / 'src')
    dist = tmp_path / 'dist'
    proc = subprocess.run(
        [sys.executable, '-m', 'pip', 'wheel', '--no-deps', '--no-build-isolation',
         '--no-index', '-w', str(dist), str(src)],
        capture_output=True, text=True, env=_clean_env(tmp_path), timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    wheels = list(dist.glob(f'{PKG}-0.1.0-*.whl'))
    assert len(wheels) == 1, list(dist.iterdir())
    names = set(zipfile.ZipFile(wheels[0]).namelist())
    data = f'{PKG}-0.1.0.data/data/share'
    assert f'{data}/{PKG}/package.xml' in names
    assert f'{data}/ament_index/resource_index/packages/{PKG}' in names
    for yaml_file in sorted((REPO / 'config').glob('*.yaml')):
        assert f'{data}/{PKG}/config/{yaml_file.name}' in names
    assert f'{data}/{PKG}/config/model.yaml' in names
    for pkg_dir in ('biped_sim', 'biped_control', 'biped_vision', 'vla_biped'):
        assert f'{pkg_dir}/__init__.py' in names
    assert not any(n.startswith('test/') for n in names)
    entry_points = zipfile.ZipFile(wheels[0]).read(
        f'{PKG}-0.1.0.dist-info/entry_points.txt').decode()
    assert 'biped = vla_biped.cli:main' in entry_points


# --------------------------------------------------------------------------- colcon

def test_colcon_build_installs_ament_python_package(tmp_path):
    if not (_have('colcon_core') and _have('colcon_ros') and _have('colcon_python_setup_py')):
        pytest.skip('colcon (colcon-core, colcon-ros, colcon-python-setup-py) not installed')
    ws = tmp_path / 'ws'
    _copy_source(ws / 'src' / PKG)
    env = _clean_env(tmp_path)
    cmd = [sys.executable, '-m', 'colcon', '--log-base', str(ws / 'log'), 'build',
           '--base-paths', 'src', '--build-base', 'B', '--install-base', 'I',
           '--event-handlers', 'console_direct+']
    proc = subprocess.run(cmd, cwd=ws, capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stdout[-6000:] + proc.stderr[-6000:]
    assert f'Finished <<< {PKG}' in proc.stdout, proc.stdout[-3000:]

    prefix = ws / 'I' / PKG
    script = prefix / 'lib' / PKG / 'biped'
    assert script.is_file(), sorted(str(p.relative_to(prefix)) for p in prefix.rglob('*'))
    assert os.access(script, os.X_OK)
    for node in ('plant', 'vision', 'controller', 'recorder'):     # `ros2 run vla_biped <node>`
        exe = prefix / 'lib' / PKG / node
        assert exe.is_file() and os.access(exe, os.X_OK), node
    assert (prefix / 'share' / PKG / 'config' / 'params.yaml').is_file()
    assert (prefix / 'share' / PKG / 'launch' / 'walk.launch.py').is_file()
    text = script.read_text()
    assert text.startswith('#!') and 'python' in text.splitlines()[0], text[:200]
    share = prefix / 'share'
    assert (share / PKG / 'package.xml').is_file()
    assert (share / PKG / 'config' / 'model.yaml').is_file()
    for yaml_file in (REPO / 'config').glob('*.yaml'):
        assert (share / PKG / 'config' / yaml_file.name).is_file(), yaml_file.name
    for launch_file in (REPO / 'launch').glob('*.launch.py'):
        assert (share / PKG / 'launch' / launch_file.name).is_file(), launch_file.name
    assert (share / 'ament_index' / 'resource_index' / 'packages' / PKG).is_file()

    # The installed console script is a real entry point, resolvable from the
    # install prefix alone (not from the source tree or the editable install).
    site = sorted(prefix.glob('lib/python3*/site-packages'))
    assert site, 'no site-packages under the install prefix'
    assert (site[0] / 'biped_sim' / '__init__.py').is_file()
    assert (site[0] / 'vla_biped' / '__init__.py').is_file()
    probe = ('import importlib.metadata as m, sys;'
             "eps = [e for e in m.entry_points(group='console_scripts') if e.name == 'biped'];"
             'print(eps[0].value, eps[0].dist.name);'
             'import biped_sim; print(biped_sim.__file__)')
    env['PYTHONPATH'] = str(site[0])
    out = subprocess.run([sys.executable, '-c', probe], cwd=tmp_path, env=env,
                         capture_output=True, text=True, check=True).stdout.split('\n')
    assert out[0] == f'vla_biped.cli:main {PKG}', out
    assert Path(out[1]).resolve().is_relative_to(site[0].resolve()), out

    if (REPO / 'vla_biped' / 'cli.py').is_file():
        # ros2-run style: the script under lib/vla_biped starts and parses arguments.
        run = subprocess.run([str(script), '--help'], cwd=tmp_path, env=env,
                             capture_output=True, text=True, timeout=60)
        assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
        assert 'usage' in run.stdout.lower(), run.stdout[-2000:]
