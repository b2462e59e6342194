"""The machine a figure was measured on, for benchmark and experiment results (stdlib only)."""

import os
import platform

__all__ = ['cpu', 'machine', 'load_average']


def cpu():
    """``<cpu model> (<n> cores)``."""
    model = platform.processor() or platform.machine()
    try:
        with open('/proc/cpuinfo', encoding='utf-8') as fh:
            model = next((line.split(':', 1)[1].strip() for line in fh
                          if line.startswith('model name')), model)
    except OSError:
        pass
    return f'{model} ({os.cpu_count()} cores)'


def machine():
    """``<cpu model> (<n> cores), <os> <release>``."""
    return f'{cpu()}, {platform.system()} {platform.release()}'


def load_average():
    """Return the 1, 5 and 15-minute load averages, or ``None`` where the OS does not say."""
    try:
        return list(os.getloadavg())
    except (OSError, AttributeError):
        return None
