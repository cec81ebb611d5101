<?xml version="1.0" encoding="UTF-8"?>
<!-- Fast DDS profile of the cell (loaded through FASTRTPS_DEFAULT_PROFILES_FILE, which
     cleaning_cell/qos.py sets when it is unset). The same transports as Fast DDS's default
     (shared memory + UDPv4), with shared-memory segments large enough for whole camera frames:
     a 640x480 organised cloud is 3.7 MB, and with the default 0.5 MB segment a writer recycles
     its buffers before a best-effort reader has read them, so sensor-data (best-effort)
     subscribers lose most frames. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>cleaning_cell_shm</transport_id>
      <type>SHM</type>
      <segment_size>33554432</segment_size>
      <maxMessageSize>33554432</maxMessageSize>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>cleaning_cell_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="cleaning_cell_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>cleaning_cell_shm</transport_id>
        <transport_id>cleaning_cell_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
