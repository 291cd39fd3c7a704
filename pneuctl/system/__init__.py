"""The machine the loop runs on: real-time scheduling, memory locking, CPU affinity, timer slack,
the CPU wake-up latency request, the garbage collector (realtime.py), and what a command's
start-up does before the loop exists (startup.py). Nothing here knows the control chain."""
