"""One helper for the graph tests that run their nodes in this process (imported as ``from spin import spin``)."""
import threading

from rclpy.executors import MultiThreadedExecutor


def spin(nodes, context, threads: int = 6):
    """A MultiThreadedExecutor of ``threads`` spinning ``nodes`` in a daemon thread: (executor, thread); stop it
    with ``executor.shutdown()`` then ``thread.join()``."""
    ex = MultiThreadedExecutor(num_threads=threads, context=context)
    for n in nodes:
        ex.add_node(n)
    th = threading.Thread(target=ex.spin, daemon=True)
    th.start()
    return ex, th
