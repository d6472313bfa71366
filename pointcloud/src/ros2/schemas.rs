//! `ros2msg` schema texts (the message definition followed by its dependencies, each after a line of 80 `=`
//! and `MSG: package/Type`), as ROS 2 Humble and later define these messages.

/// Schema of `sensor_msgs/msg/PointCloud2`.
pub const POINTCLOUD2_SCHEMA: &str = concat!(
    "std_msgs/Header header\nuint32 height\nuint32 width\nPointField[] fields\nbool is_bigendian\n",
    "uint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense\n",
    "================================================================================\nMSG: std_msgs/Header\n",
    "builtin_interfaces/Time stamp\nstring frame_id\n",
    "================================================================================\nMSG: builtin_interfaces/Time\n",
    "int32 sec\nuint32 nanosec\n",
    "================================================================================\nMSG: sensor_msgs/PointField\n",
    "uint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\nuint8 UINT16=4\nuint8 INT32=5\nuint8 UINT32=6\n",
    "uint8 FLOAT32=7\nuint8 FLOAT64=8\nstring name\nuint32 offset\nuint8 datatype\nuint32 count\n",
);

/// Schema of `visualization_msgs/msg/MarkerArray`.
pub const MARKER_ARRAY_SCHEMA: &str = concat!(
    "Marker[] markers\n",
    "================================================================================\nMSG: visualization_msgs/Marker\n",
    "int32 ARROW=0\nint32 CUBE=1\nint32 SPHERE=2\nint32 CYLINDER=3\nint32 LINE_STRIP=4\nint32 LINE_LIST=5\n",
    "int32 CUBE_LIST=6\nint32 SPHERE_LIST=7\nint32 POINTS=8\nint32 TEXT_VIEW_FACING=9\nint32 MESH_RESOURCE=10\n",
    "int32 TRIANGLE_LIST=11\nint32 ADD=0\nint32 MODIFY=0\nint32 DELETE=2\nint32 DELETEALL=3\n",
    "std_msgs/Header header\nstring ns\nint32 id\nint32 type\nint32 action\ngeometry_msgs/Pose pose\n",
    "geometry_msgs/Vector3 scale\nstd_msgs/ColorRGBA color\nbuiltin_interfaces/Duration lifetime\n",
    "bool frame_locked\ngeometry_msgs/Point[] points\nstd_msgs/ColorRGBA[] colors\nstring texture_resource\n",
    "sensor_msgs/CompressedImage texture\nUVCoordinate[] uv_coordinates\nstring text\nstring mesh_resource\n",
    "MeshFile mesh_file\nbool mesh_use_embedded_materials\n",
    "================================================================================\nMSG: std_msgs/Header\n",
    "builtin_interfaces/Time stamp\nstring frame_id\n",
    "================================================================================\nMSG: builtin_interfaces/Time\n",
    "int32 sec\nuint32 nanosec\n",
    "================================================================================\nMSG: geometry_msgs/Pose\n",
    "Point position\nQuaternion orientation\n",
    "================================================================================\nMSG: geometry_msgs/Point\n",
    "float64 x\nfloat64 y\nfloat64 z\n",
    "================================================================================\nMSG: geometry_msgs/Quaternion\n",
    "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
    "================================================================================\nMSG: geometry_msgs/Vector3\n",
    "float64 x\nfloat64 y\nfloat64 z\n",
    "================================================================================\nMSG: std_msgs/ColorRGBA\n",
    "float32 r\nfloat32 g\nfloat32 b\nfloat32 a\n",
    "================================================================================\nMSG: builtin_interfaces/Duration\n",
    "int32 sec\nuint32 nanosec\n",
    "================================================================================\nMSG: sensor_msgs/CompressedImage\n",
    "std_msgs/Header header\nstring format\nuint8[] data\n",
    "================================================================================\nMSG: visualization_msgs/UVCoordinate\n",
    "float32 u\nfloat32 v\n",
    "================================================================================\nMSG: visualization_msgs/MeshFile\n",
    "string filename\nuint8[] data\n",
);
