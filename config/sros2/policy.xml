<?xml version="1.0" encoding="UTF-8"?>
<!-- SROS2 access control for gravsnake (docs/install.md, "DDS security"): only the controller's
     enclave may write the actuator topics, only the sim's (the drive's) the joint states.
     Not exercised in the venv: the ros-jazzy-* wheels' Fast DDS is built without security. -->
<policy version="0.2.0">
  <enclaves>
    <enclave path="/gravsnake/controller">
      <profiles>
        <profile ns="/" node="controller">
          <topics publish="ALLOW">
            <topic>/tilt/setpoint</topic>
            <topic>/brakes/command</topic>
            <topic>/azimuth/setpoint</topic>
            <topic>/diagnostics</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/joint_states</topic>
            <topic>/brakes/state</topic>
            <topic>/clock</topic>
            <topic>/parameter_events</topic>
          </topics>
          <actions execute="ALLOW">
            <action>/controller/move_link</action>
            <action>/controller/set_brakes</action>
            <action>/controller/rotate_azimuth</action>
          </actions>
          <services reply="ALLOW">
            <service>~describe_parameters</service>
            <service>~get_parameter_types</service>
            <service>~get_parameters</service>
            <service>~list_parameters</service>
            <service>~set_parameters</service>
            <service>~set_parameters_atomically</service>
            <service>~get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/gravsnake/sim">
      <profiles>
        <!-- the simulator; the robot's driver node takes this enclave in its place -->
        <profile ns="/" node="sim">
          <topics publish="ALLOW">
            <topic>/joint_states</topic>
            <topic>/brakes/state</topic>
            <topic>/clock</topic>
            <topic>/diagnostics</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/tilt/setpoint</topic>
            <topic>/brakes/command</topic>
            <topic>/azimuth/setpoint</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~describe_parameters</service>
            <service>~get_parameter_types</service>
            <service>~get_parameters</service>
            <service>~list_parameters</service>
            <service>~set_parameters</service>
            <service>~set_parameters_atomically</service>
            <service>~get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/gravsnake/sequencer">
      <profiles>
        <profile ns="/" node="sequencer">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/joint_states</topic>
            <topic>/brakes/state</topic>
            <topic>/clock</topic>
            <topic>/parameter_events</topic>
          </topics>
          <actions call="ALLOW">
            <action>/controller/move_link</action>
            <action>/controller/set_brakes</action>
          </actions>
          <actions execute="ALLOW">
            <action>/sequencer/deploy_link</action>
            <action>/sequencer/deploy</action>
          </actions>
          <services reply="ALLOW">
            <service>~describe_parameters</service>
            <service>~get_parameter_types</service>
            <service>~get_parameters</service>
            <service>~list_parameters</service>
            <service>~set_parameters</service>
            <service>~set_parameters_atomically</service>
            <service>~get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
  </enclaves>
</policy>
