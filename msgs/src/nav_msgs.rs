//! `nav_msgs`: Odometry, the ego state on `/ego/odom`.
use serde::{Deserialize, Serialize};

use crate::geometry_msgs::{PoseWithCovariance, TwistWithCovariance};
use crate::std_msgs::Header;

/// `nav_msgs/msg/Odometry`: pose in `header.frame_id`, twist in `child_frame_id`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Odometry {
    pub header: Header,
    pub child_frame_id: String,
    pub pose: PoseWithCovariance,
    pub twist: TwistWithCovariance,
}

impl Odometry {
    /// True when every number in the message is finite (NaN or infinity poison a policy).
    pub fn is_finite(&self) -> bool {
        let p = &self.pose.pose;
        let t = &self.twist.twist;
        [p.position.x, p.position.y, p.position.z]
            .into_iter()
            .chain([p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w])
            .chain([t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z])
            .chain(self.pose.covariance)
            .chain(self.twist.covariance)
            .all(f64::is_finite)
    }
}

crate::ros_message!(Odometry => "nav_msgs/msg/Odometry");
