"""precision=auto: the float format the learner computes in, from what the hardware offers;
and the CPU kernels TensorFlow runs with (building.choose_cpu_kernels chooses them)."""
import os


def compute_precision(setting):
    """precision=auto: mixed_bfloat16 where the hardware multiplies in bfloat16 (a GPU of
    compute capability 8.0 or later; a CPU with AMX or AVX512-BF16), float32 elsewhere."""
    if setting != "auto":
        return setting
    return "mixed_bfloat16" if has_bfloat16() else "float32"


def has_bfloat16():
    import tensorflow as tf  # here: cpu_flags and cpu_kernels are read before TF is imported
    gpus = tf.config.list_physical_devices("GPU")
    if gpus:
        details = tf.config.experimental.get_device_details(gpus[0])
        return tuple(details.get("compute_capability", (0, 0))) >= (8, 0)
    return bool(cpu_flags() & {"amx_bf16", "avx512_bf16"})


def cpu_flags():
    """The CPU's feature flags as Linux lists them; none elsewhere (float32 is then kept)."""
    try:
        with open("/proc/cpuinfo") as info:
            lines = [line for line in info if line.startswith("flags")]
    except OSError:
        return set()
    return set(lines[0].split(":", 1)[1].split()) if lines else set()


def cpu_kernels():
    """The CPU kernels TensorFlow runs with: onednn or eigen (read from TensorFlow where it
    says, else from TF_ENABLE_ONEDNN_OPTS), as a checkpoint and the run's first lines record."""
    try:
        from tensorflow.python.util import _pywrap_util_port
        return "onednn" if _pywrap_util_port.IsMklEnabled() else "eigen"
    except (ImportError, AttributeError):
        return "onednn" if os.environ.get("TF_ENABLE_ONEDNN_OPTS") == "1" else "eigen"
