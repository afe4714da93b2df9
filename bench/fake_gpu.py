"""pytest -p fake_gpu: TensorFlow says it sees a GPU (compute capability 9.0), so the code takes
its GPU branches (no NumPy actor, no learner thread, precision=auto -> mixed_bfloat16) while the
ops still run on the CPU. Not a GPU test: a check of the tests' own CPU assumptions. Importing
it changes nothing; the plugin's pytest_configure does."""
import os

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")  # before TensorFlow, as conftest.py does
import tensorflow as tf  # noqa: E402


def with_a_gpu(list_physical_devices):
    """TensorFlow's list_physical_devices, with one GPU listed."""
    def listed(device_type=None):
        if device_type == "GPU":
            return [tf.config.PhysicalDevice("/physical_device:GPU:0", "GPU")]
        return list_physical_devices(device_type)
    return listed


def pytest_configure(config):
    tf.config.list_physical_devices = with_a_gpu(tf.config.list_physical_devices)
    tf.config.experimental.get_device_details = lambda device: {"compute_capability": (9, 0),
                                                                  "device_name": "fake"}
