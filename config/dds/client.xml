<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS profile of a tool's participant (the demo, the CLI, the tests' client), set by
     gravsnake_control.ros.ros_util.quick_announcements: it announces itself every 0.25 s instead of
     Fast DDS's 3 s. A node started after the tool otherwise learns of it only at the tool's next
     announcement, up to 3 s later. The nodes keep Fast DDS's defaults. -->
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
