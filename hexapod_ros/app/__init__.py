"""The application layer: planning, the bridge's executor, the campaign, identification and diagnosis.

Above ``core``, ``io`` and ``hardware``; below ``nodes`` and ``cli``; never imports rclpy.
"""
