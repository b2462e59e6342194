"""
The RTPS ports of a ROS domain, and whether a participant lqgame did not start binds one.

DDSI-RTPS gives every domain a block of well-known UDP ports; a domain whose
ports are bound on this host has participants on it (a node started by hand,
another program's). The lease allocator (:mod:`.lease`) skips such domains.
"""

__all__ = ['domain_ports', 'domain_port_in_use', 'RTPS_PORT_BASE', 'RTPS_DOMAIN_GAIN']

RTPS_PORT_BASE, RTPS_DOMAIN_GAIN = 7400, 250   # DDSI-RTPS well-known ports: PB + DG * domain


def domain_ports(domain_id):
    """
    Return the UDP ports of a domain's RTPS participants (the well-known ports of DDSI-RTPS).

    Port ``7400 + 250 d`` is the domain's discovery (multicast) port; its
    participants' unicast ports follow it (``+10 + 2 i``, ``+11 + 2 i`` for
    participant ``i``), all below the next domain's.

    Parameters
    ----------
    domain_id : int
        The domain.

    Returns
    -------
    range
        The ports ``7400 + 250 d`` up to the next domain's first.

    """
    first = RTPS_PORT_BASE + RTPS_DOMAIN_GAIN * domain_id
    return range(first, first + RTPS_DOMAIN_GAIN)


def domain_port_in_use(domain_id, tables=('/proc/net/udp', '/proc/net/udp6')):
    """
    Return a bound UDP port of ``domain_id``'s RTPS ports on this host, or ``None``.

    A participant of the domain (a node started by hand, another program's)
    binds its discovery or unicast ports; lqgame's own leases are the lock
    files, these are everyone's. Read from the kernel's socket tables
    (``/proc/net/udp``); where they cannot be read, ``None``.

    Parameters
    ----------
    domain_id : int
        The domain.
    tables : tuple of str, optional
        The socket tables to read.

    Returns
    -------
    int or None
        The first bound port found.

    """
    ports = domain_ports(domain_id)
    for table in tables:
        try:
            with open(table, encoding='ascii', errors='replace') as fh:
                rows = fh.read().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            fields = row.split()
            try:
                port = int(fields[1].rsplit(':', 1)[1], 16)
            except (IndexError, ValueError):
                continue
            if port in ports:
                return port
    return None
