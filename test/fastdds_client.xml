<?xml version="1.0" encoding="UTF-8" ?>
<!-- The test process's DDS participants (rostools.Client) announce themselves every 0.25 s
     instead of Fast DDS's 3 s. A node started after the client otherwise learns of it only at
     the client's next announcement, up to 3 s later, and every test paid that wait. The nodes
     under test keep the defaults: rostools hands this file to the test process alone. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="gravsnake_test_client" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseAnnouncement><sec>0</sec><nanosec>250000000</nanosec></leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>
