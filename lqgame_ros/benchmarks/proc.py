"""What the benchmarks read about a process from ``/proc`` (Linux): CPU time, peak memory."""

import os

__all__ = ['cpu_seconds', 'vm_hwm_kib']

_CLOCK_TICKS = os.sysconf('SC_CLK_TCK') if hasattr(os, 'sysconf') else 100


def cpu_seconds(pid):
    """User + system CPU time of a process (all its threads), or ``None`` if it is gone."""
    try:
        with open(f'/proc/{pid}/stat', 'rb') as fh:
            fields = fh.read().rsplit(b')', 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / _CLOCK_TICKS
    except (OSError, IndexError, ValueError):
        return None


def vm_hwm_kib(pid):
    """Peak resident memory (VmHWM) of a process in KiB, or ``None`` if it is gone."""
    try:
        with open(f'/proc/{pid}/status', encoding='ascii') as fh:
            for line in fh:
                if line.startswith('VmHWM:'):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return None
