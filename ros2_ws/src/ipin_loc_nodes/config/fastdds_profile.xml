<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of ipin-loc (loaded through FASTRTPS_DEFAULT_PROFILES_FILE by `ipin-loc run`,
  `ipin-loc graph`, the benchmarks and the tests; runtime/dds_profile.py).
  The reliable writers' heartbeat period: Fast DDS defaults to 3 s, so a lost sample was repaired
  and a writer's last sample acknowledged up to 3 s late (the player's acknowledgement wait was
  3.1-3.6 s for every log). 100 ms makes both proportionate. The ROS QoS (history, reliability,
  durability) still comes from the code: this file only sets what ROS QoS does not.
  Intra-process delivery off: with it, a publish to a reader of the same process runs that
  reader's listener in the publishing thread, and the single-process graph (one executor for
  every node) stalled now and then with a full reader it could not serve; through shared
  memory a publish never waits on its own executor.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <library_settings>
    <intraprocess_delivery>OFF</intraprocess_delivery>
  </library_settings>
  <data_writer profile_name="ipin_loc_default_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>100000000</nanosec>
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
