"""How the limbd process deals with the host it runs on, apart from what limbd computes.

Each module adjusts or reports to the operating system under the process, never touches the
data: ``blas_threads`` (numpy's BLAS pool kept to one thread, so a 100 Hz loop does not spin a
second core), ``malloc_tuning`` (glibc's mmap threshold fixed, so a long-running heap does not
creep), ``sdnotify`` (READY/STATUS/WATCHDOG to systemd's notify socket) and ``proc_fds`` (what
a process holds open, from ``/proc``). Apart from the package's top level so that the top level
holds the daemon's own parts only.
"""
