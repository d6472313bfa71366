//! `ros2msg` schema texts (the message definition followed by its dependencies, each after a line of 80 `=`
//! and `MSG: package/Type`), as ROS 2 Humble and later define these messages.

/// The section of a dependency: the separator line, then `MSG: <type>` and its definition.
macro_rules! dep {
    ($name:literal, $body:expr) => {
        concat!(
            "================================================================================\nMSG: ",
            $name,
            "\n",
            $body
        )
    };
}

macro_rules! header {
    () => {
        concat!(
            dep!("std_msgs/Header", "builtin_interfaces/Time stamp\nstring frame_id\n"),
            dep!("builtin_interfaces/Time", "int32 sec\nuint32 nanosec\n"),
        )
    };
}

macro_rules! point {
    () => {
        dep!("geometry_msgs/Point", "float64 x\nfloat64 y\nfloat64 z\n")
    };
}

macro_rules! quaternion {
    () => {
        dep!("geometry_msgs/Quaternion", "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n")
    };
}

macro_rules! vector3 {
    () => {
        dep!("geometry_msgs/Vector3", "float64 x\nfloat64 y\nfloat64 z\n")
    };
}

/// Schema of `sensor_msgs/msg/PointCloud2`.
pub const POINTCLOUD2_SCHEMA: &str = concat!(
    "std_msgs/Header header\nuint32 height\nuint32 width\nPointField[] fields\nbool is_bigendian\n",
    "uint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense\n",
    header!(),
    dep!(
        "sensor_msgs/PointField",
        concat!(
            "uint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\nuint8 UINT16=4\nuint8 INT32=5\nuint8 UINT32=6\n",
            "uint8 FLOAT32=7\nuint8 FLOAT64=8\nstring name\nuint32 offset\nuint8 datatype\nuint32 count\n",
        )
    ),
);

/// Schema of `visualization_msgs/msg/MarkerArray`.
pub const MARKER_ARRAY_SCHEMA: &str = concat!(
    "Marker[] markers\n",
    dep!(
        "visualization_msgs/Marker",
        concat!(
            "int32 ARROW=0\nint32 CUBE=1\nint32 SPHERE=2\nint32 CYLINDER=3\nint32 LINE_STRIP=4\nint32 LINE_LIST=5\n",
            "int32 CUBE_LIST=6\nint32 SPHERE_LIST=7\nint32 POINTS=8\nint32 TEXT_VIEW_FACING=9\n",
            "int32 MESH_RESOURCE=10\nint32 TRIANGLE_LIST=11\nint32 ADD=0\nint32 MODIFY=0\nint32 DELETE=2\n",
            "int32 DELETEALL=3\nstd_msgs/Header header\nstring ns\nint32 id\nint32 type\nint32 action\n",
            "geometry_msgs/Pose pose\ngeometry_msgs/Vector3 scale\nstd_msgs/ColorRGBA color\n",
            "builtin_interfaces/Duration lifetime\nbool frame_locked\ngeometry_msgs/Point[] points\n",
            "std_msgs/ColorRGBA[] colors\nstring texture_resource\nsensor_msgs/CompressedImage texture\n",
            "UVCoordinate[] uv_coordinates\nstring text\nstring mesh_resource\nMeshFile mesh_file\n",
            "bool mesh_use_embedded_materials\n",
        )
    ),
    header!(),
    dep!("geometry_msgs/Pose", "Point position\nQuaternion orientation\n"),
    point!(),
    quaternion!(),
    vector3!(),
    dep!("std_msgs/ColorRGBA", "float32 r\nfloat32 g\nfloat32 b\nfloat32 a\n"),
    dep!("builtin_interfaces/Duration", "int32 sec\nuint32 nanosec\n"),
    dep!("sensor_msgs/CompressedImage", "std_msgs/Header header\nstring format\nuint8[] data\n"),
    dep!("visualization_msgs/UVCoordinate", "float32 u\nfloat32 v\n"),
    dep!("visualization_msgs/MeshFile", "string filename\nuint8[] data\n"),
);

/// Schema of `sensor_msgs/msg/Image`.
pub const IMAGE_SCHEMA: &str = concat!(
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\n",
    "uint8[] data\n",
    header!(),
);

/// Schema of `sensor_msgs/msg/CameraInfo`.
pub const CAMERA_INFO_SCHEMA: &str = concat!(
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\n",
    "float64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\nRegionOfInterest roi\n",
    header!(),
    dep!(
        "sensor_msgs/RegionOfInterest",
        "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n"
    ),
);

/// Schema of `geometry_msgs/msg/PoseArray`.
pub const POSE_ARRAY_SCHEMA: &str = concat!(
    "std_msgs/Header header\nPose[] poses\n",
    header!(),
    dep!("geometry_msgs/Pose", "Point position\nQuaternion orientation\n"),
    point!(),
    quaternion!(),
);

/// Schema of `tf2_msgs/msg/TFMessage`.
pub const TF_MESSAGE_SCHEMA: &str = concat!(
    "geometry_msgs/TransformStamped[] transforms\n",
    dep!(
        "geometry_msgs/TransformStamped",
        "std_msgs/Header header\nstring child_frame_id\nTransform transform\n"
    ),
    header!(),
    dep!("geometry_msgs/Transform", "Vector3 translation\nQuaternion rotation\n"),
    vector3!(),
    quaternion!(),
);

#[cfg(test)]
mod tests {
    use super::*;

    /// Each schema names every type it uses once, after a separator line.
    #[test]
    fn every_dependency_once() {
        for (schema, deps) in [
            (POINTCLOUD2_SCHEMA, 3),
            (MARKER_ARRAY_SCHEMA, 12),
            (IMAGE_SCHEMA, 2),
            (CAMERA_INFO_SCHEMA, 3),
            (POSE_ARRAY_SCHEMA, 5),
            (TF_MESSAGE_SCHEMA, 6),
        ] {
            let sections: Vec<&str> = schema
                .split("================================================================================\n")
                .collect();
            assert_eq!(sections.len(), deps + 1, "{schema}");
            let mut names: Vec<&str> = sections[1..].iter().map(|s| s.lines().next().unwrap_or("")).collect();
            assert!(names.iter().all(|n| n.starts_with("MSG: ")), "{names:?}");
            names.sort_unstable();
            names.dedup();
            assert_eq!(names.len(), deps, "{names:?}");
        }
    }
}
