"""utils.machine(): every result file names the machine it was made on."""

import json

from eetg_jax import utils


def test_machine_names_the_cpu_cores_and_accelerator():
    m = utils.machine()
    assert isinstance(m["cpu"], str) and m["cpu"].strip()
    assert isinstance(m["cores"], int) and m["cores"] >= 1
    assert isinstance(m["platform"], str) and m["platform"]
    assert isinstance(m["accelerator"], str) and m["accelerator"]
    assert isinstance(m["devices"], int) and m["devices"] >= 1
    assert json.loads(json.dumps(m)) == m  # goes into JSON files as it is


def test_machine_name_reads_old_strings_and_new_dicts():
    # files written before machine() hold a string (platform.platform() or a label)
    assert utils.machine_name("Linux-6.18-x86_64") == "Linux-6.18-x86_64"
    m = {"cpu": "AMD EPYC", "cores": 2, "accelerator": "cpu", "devices": 1}
    assert utils.machine_name(m) == "AMD EPYC, 2 cores"
    gpu = {**m, "cores": 16, "accelerator": "NVIDIA H100", "devices": 2}
    assert utils.machine_name(gpu) == "2 x NVIDIA H100 (AMD EPYC, 16 cores)"
    assert utils.machine_name({**gpu, "name": "the lab's box"}) == "the lab's box"
    assert utils.machine_name(None) == "?"
