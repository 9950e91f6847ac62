"""The bag verbs on what other tools write and on what a crash leaves (issues 19 and 20).

Bags of the three storage forms (MCAP, sqlite3, zstd file-compressed; rosbags' writer) and
the project's own MCAP (the recorder's writer) through `delfly bag info`, `delfly bag play`,
`delfly evaluate` and `learn_textons`; `bag info` reads the serialization format and the
distro from the bag, keeps service-event topics apart and counts the bytes really lost; a
crashed bag whose first chunk is damaged plays, repairs and evaluates its intact chunks.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from delfly_bringup.experiments import learn_textons
from delfly_bringup.experiments.offline_eval import main as evaluate_main
from delfly_sim_bridge.bag import BagReader
from delfly_sim_bridge.bag.damage import crashed_copy
from delfly_sim_bridge.bag.sample import write_flight
from delfly_ssl_learner.core.textons import load_dictionary
from rosbags.rosbag2 import Writer
from rosbags.typesys import Stores, get_typestore

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[3]
FORMS = {  # name: (storage, compression mode, writer); 'ours' is the recorder's writer
    'ours': ('mcap', 'none', 'project'),
    'mcap': ('mcap', 'none', 'rosbags'),
    'sqlite3': ('sqlite3', 'none', 'rosbags'),
    'sqlite3-file': ('sqlite3', 'file', 'rosbags'),
    'mcap-file': ('mcap', 'file', 'rosbags'),
}


def delfly(*args: str, timeout: float = 90) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, '-m', 'delfly_bringup.cli', *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=dict(os.environ),
    )


@pytest.fixture(scope='module')
def flights(tmp_path_factory):
    """One 8 s flight (400 messages) in every form."""
    root = tmp_path_factory.mktemp('forms')
    for name, (storage, mode, writer) in FORMS.items():
        write_flight(
            str(root / name), 8.0, 2, storage=storage, compression_mode=mode, writer=writer
        )
    return {name: root / name for name in FORMS}


@pytest.mark.parametrize('name', sorted(FORMS))
def test_bag_info_reads_every_form(flights, name):
    storage, _, writer = FORMS[name]
    done = delfly('bag', 'info', str(flights[name]))
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert f'Storage id:        {storage}' in lines
    assert f'ROS Distro:        {"jazzy" if writer == "project" else "rosbags"}' in lines
    assert 'Messages:          400' in lines
    row = 'Topic: /proximity | Type: sensor_msgs/msg/Range | Count: 80 | Serialization Format: cdr'
    assert any(line.endswith(row) for line in lines), done.stdout
    assert not any(line.startswith('Damaged:') for line in lines)


@pytest.mark.parametrize('name', sorted(FORMS))
def test_evaluate_reads_every_form(flights, name, tmp_path, capsys):
    """Before: 'does not start with the MCAP magic' for all but MCAP."""
    output = tmp_path / 'eval'
    code = evaluate_main([str(flights[name]), '--output', str(output), '--in-flight-seconds', '2'])
    assert code == 0, capsys.readouterr().err
    document = json.loads((output / 'evaluation.json').read_text())
    assert document['coverage']['read_messages'] == 400
    assert document['coverage']['complete'] is True


def test_learn_textons_reads_an_sqlite3_and_a_file_compressed_bag(flights, tmp_path, capsys):
    ids = []
    for name in ('ours', 'sqlite3', 'sqlite3-file'):
        output = tmp_path / f'{name}.json'
        args = ['-o', str(output), '--textons', '4', '--stride', '8', '--iterations', '100']
        assert learn_textons.main([str(flights[name]), *args, '--patches-per-image', '20']) == 0
        assert 'read 10 of 80 images' in capsys.readouterr().out
        ids.append(load_dictionary(output).dictionary_id)
    assert len(set(ids)) == 1  # the same images, whatever the storage


def write_rosbags(path: Path, topics: list[tuple[str, str, str]]) -> None:
    """An sqlite3 bag by rosbags' writer: (topic, type, serialization format), 3 each."""
    store = get_typestore(Stores.ROS2_JAZZY)
    string = store.serialize_cdr(
        store.types['std_msgs/msg/String'](data='x'), 'std_msgs/msg/String'
    )
    with Writer(path, version=9) as bag:
        for topic, typename, fmt in topics:
            connection = bag.add_connection(
                topic,
                typename,
                msgdef='string data' if typename not in store.types else None,
                rihs01='RIHS01_' + '0' * 64 if typename not in store.types else None,
                typestore=store,
                serialization_format=fmt,
            )
            for stamp in range(3):
                bag.write(connection, stamp, string)


def test_bag_info_keeps_service_events_apart_and_shows_each_format(tmp_path):
    """Before: every topic said 'cdr', the service-event topic was listed as a topic and
    counted in Messages, the distro was 'jazzy' whatever the bag said."""
    bag = tmp_path / 'mixed'
    write_rosbags(
        bag,
        [
            ('/chatter', 'std_msgs/msg/String', 'cdr'),
            ('/odd', 'std_msgs/msg/String', 'wrong_format'),
            ('/add_two_ints/_service_event', 'example_interfaces/srv/AddTwoInts_Event', 'cdr'),
        ],
    )
    done = delfly('bag', 'info', str(bag))
    assert done.returncode == 0, done.stderr
    text = done.stdout
    assert 'ROS Distro:        rosbags' in text and 'Storage id:        sqlite3' in text
    assert 'Messages:          6\n' in text
    assert (
        '/odd | Type: std_msgs/msg/String | Count: 3 | Serialization Format: wrong_format' in text
    )
    assert '_service_event' not in text
    assert 'Service:           1\n' in text
    assert (
        'Service information: Service: /add_two_ints | Type: example_interfaces/srv/AddTwoInts '
        '| Event Count: 3 | Serialization Format: cdr'
    ) in text


def conformance_file(name: str, target: Path) -> Path:
    """One variant of the MCAP conformance suite, by the sim bridge tests' generator."""
    path = REPO / 'src' / 'delfly_sim_bridge' / 'test' / 'mcap_variants.py'
    spec = importlib.util.spec_from_file_location('mcap_variants', path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules['mcap_variants'] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    variant = next(v for v in module.variants() if v.name == name)
    target.write_bytes(module.generate(variant))
    return target


def test_bag_info_damage_line_counts_the_bytes_really_lost(tmp_path):
    """Before: a padded file said 'Damaged: ... 1075 bytes lost' with all 10 read."""
    padded = conformance_file('TenMessages-ch-chx-mx-pad-st', tmp_path / 'padded.mcap')
    done = delfly('bag', 'info', str(padded))
    assert done.returncode == 0, done.stderr
    assert 'Messages:          10' in done.stdout and 'Damaged' not in done.stdout
    assert 'Topic: example | Type: Example | Count: 10 | Serialization Format: a' in done.stdout
    assert 'ROS Distro:        unknown' in done.stdout
    # A bad byte in one chunk of three: that chunk's bytes are lost, not the rest of the file.
    bag = tmp_path / 'flight'
    write_flight(str(bag), 2.0, 1, compression='none')
    reader = BagReader(bag)
    (file,) = reader.files
    data = bytearray(file.read_bytes())
    data[len(data) // 2] ^= 0xFF
    file.write_bytes(bytes(data))
    done = delfly('bag', 'info', str(bag))
    damaged = [line for line in done.stdout.splitlines() if line.startswith('Damaged:')]
    assert len(damaged) == 1, done.stdout
    start, stop, size, lost = map(
        int,
        re.search(
            r'bytes (\d+)\.\.(\d+) of (\d+) not read \((\d+) bytes lost', damaged[0]
        ).groups(),
    )
    assert lost == stop - start and 0 < lost < size // 2 and stop < size


def test_unsupported_forms_are_one_line(flights, tmp_path):
    bag = tmp_path / 'other'
    bag.mkdir()
    metadata = (flights['ours'] / 'metadata.yaml').read_text()
    (bag / 'metadata.yaml').write_text(
        metadata.replace('storage_identifier: mcap', 'storage_identifier: hdf5')
    )
    done = delfly('bag', 'info', str(bag))
    assert done.returncode == 1
    assert done.stderr.strip().splitlines() == [
        f"delfly bag info: {bag}: storage 'hdf5' is not supported (mcap and sqlite3 are)"
    ]


@pytest.fixture(scope='module')
def crashed(flights, tmp_path_factory):
    return crashed_copy(flights['ours'], tmp_path_factory.mktemp('crashed'))


def test_a_crashed_bag_with_its_first_chunk_damaged_plays_repairs_and_evaluates(
    crashed, tmp_path, capsys
):
    """Before: bag play exit 78, repair_bag exit 1, evaluate exit 1, 0 messages."""
    bag, intact = crashed
    total = sum(intact.values())
    assert total > 150
    played = delfly('bag', 'play', str(bag), '-r', '10')
    assert played.returncode == 0, played.stdout + played.stderr
    assert f'replay finished: {total} messages published' in played.stdout + played.stderr
    repaired = tmp_path / 'repaired'
    done = delfly('run', 'delfly_sim_bridge', 'repair_bag', str(bag), str(repaired), '--quiet')
    assert done.returncode == 0, done.stderr
    assert f'({total} messages)' in done.stdout
    output = tmp_path / 'eval'
    assert evaluate_main([str(bag), '--output', str(output), '--in-flight-seconds', '1']) == 0
    covered = json.loads((output / 'evaluation.json').read_text())['coverage']
    assert covered['read_messages'] == total and covered['truncated'] is True
