"""Between the wire and the core, without ROS: message definitions, CDR layouts, conversions.

- :mod:`.msgdefs`: ``.msg`` definitions found under ``AMENT_PREFIX_PATH``,
  and the full ``ros2msg`` schema text rosbag2 embeds in MCAP;
- :mod:`.cdr`: fixed CDR layouts built from those definitions, to encode
  a whole period's sample messages at once and read fields without
  deserializing;
- :mod:`.convert`: stamps, commands, period reports and sample fields.
"""
