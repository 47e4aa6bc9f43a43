"""The suite's sanitizer builds: one set of flags, one probe for gcc's runtime, one verdict on a run."""

import shutil
import subprocess

import pytest

FLAGS = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-g", "-O1"]
"""AddressSanitizer and UBSan, a report ends the program."""


def sanitizer_flags(tmp_path) -> list[str]:
    """:data:`FLAGS`, or the test skipped where gcc is missing or has no sanitizer runtime."""
    gcc = shutil.which("gcc")
    probe = tmp_path / "probe.c"
    probe.write_text("int main(void) { return 0; }\n")
    if gcc is None or subprocess.run([gcc, *FLAGS, str(probe), "-o", str(tmp_path / "probe")],
                                     capture_output=True).returncode:
        pytest.skip("gcc has no AddressSanitizer runtime here")
    return list(FLAGS)


def reported(stderr: str) -> bool:
    """Whether a sanitized run's stderr holds a sanitizer's report."""
    return "Sanitizer" in stderr or "runtime error" in stderr
