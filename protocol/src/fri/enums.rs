//! The FRI enumerations, with the numeric values of KUKA's generated code (`FRIMessages.pb.h`).

use super::FriError;

macro_rules! fri_enum {
    ($(#[$doc:meta])* $name:ident, $field:literal { $($(#[$vdoc:meta])* $variant:ident = $value:literal),+ $(,)? }) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        #[repr(i32)]
        pub enum $name {
            $($(#[$vdoc])* $variant = $value),+
        }

        impl $name {
            /// Every value, in numeric order.
            pub const ALL: &'static [$name] = &[$($name::$variant),+];

            /// The enum for a wire value; an unknown value is [`FriError::InvalidEnum`].
            pub fn from_wire(value: i32) -> Result<Self, FriError> {
                match value {
                    $($value => Ok($name::$variant),)+
                    _ => Err(FriError::InvalidEnum { field: $field, value }),
                }
            }

            /// The wire value.
            pub fn to_wire(self) -> i32 {
                self as i32
            }
        }
    };
}

fri_enum!(
    /// `FRISessionState`: where the controller's FRI session is.
    SessionState, "sessionState" {
        /// No FRI session.
        Idle = 0,
        /// Monitoring, but the connection quality is too low to command.
        MonitoringWait = 1,
        /// Monitoring with good quality; commanding may begin.
        MonitoringReady = 2,
        /// The robot program started commanding; the client must send joint positions.
        CommandingWait = 3,
        /// The client's commands drive the robot.
        CommandingActive = 4,
    }
);

fri_enum!(
    /// `FRIConnectionQuality`, derived by the controller from the client's latency and loss.
    ConnectionQuality, "quality" {
        /// Unusable.
        Poor = 0,
        /// Insufficient for command mode.
        Fair = 1,
        /// Enough to command.
        Good = 2,
        /// Best.
        Excellent = 3,
    }
);

fri_enum!(
    /// `SafetyState` of the controller.
    SafetyState, "safetyState" {
        /// No safety stop.
        NormalOperation = 0,
        /// Safety stop 0: drives off at once.
        SafetyStopLevel0 = 1,
        /// Safety stop 1: braked stop, then drives off.
        SafetyStopLevel1 = 2,
        /// Safety stop 2: braked stop, drives stay on.
        SafetyStopLevel2 = 3,
    }
);

fri_enum!(
    /// `OperationMode` of the controller.
    OperationMode, "operationMode" {
        /// T1, reduced speed.
        TestMode1 = 0,
        /// T2.
        TestMode2 = 1,
        /// AUT.
        AutomaticMode = 2,
    }
);

fri_enum!(
    /// `DriveState` of one joint.
    DriveState, "driveState" {
        /// Drive off.
        Off = 0,
        /// Switching on or off.
        Transitioning = 1,
        /// Drive on.
        Active = 2,
    }
);

fri_enum!(
    /// `ControlMode` of the robot program.
    ControlMode, "controlMode" {
        /// Position control.
        Position = 0,
        /// Cartesian impedance control.
        CartesianImpedance = 1,
        /// Joint impedance control.
        JointImpedance = 2,
        /// None.
        NoControlMode = 3,
    }
);

fri_enum!(
    /// `ClientCommandMode`: what the client's commands contain.
    ClientCommandMode, "clientCommandMode" {
        /// No commands.
        NoCommandMode = 0,
        /// Joint positions (2.x calls it JOINT_POSITION).
        Position = 1,
        /// Cartesian wrench overlay.
        Wrench = 2,
        /// Joint torque overlay.
        Torque = 3,
        /// Cartesian pose (FRI 2.5 and later).
        CartesianPose = 4,
    }
);

fri_enum!(
    /// `RedundancyStrategy` (FRI 2.x): how the redundant degree of freedom is given.
    RedundancyStrategy, "redundancyStrategy" {
        /// The angle of joint A3 (the elbow's swivel).
        E1 = 0,
        /// No strategy.
        None = 4,
    }
);

fri_enum!(
    /// `OverlayType` of the robot program.
    OverlayType, "overlayType" {
        /// No overlay.
        NoOverlay = 0,
        /// Joint overlay.
        Joint = 1,
        /// Cartesian overlay.
        Cartesian = 2,
    }
);

fri_enum!(
    /// `FriIOType` of one I/O value.
    IoType, "type" {
        /// Boolean.
        Boolean = 0,
        /// Digital (integer).
        Digital = 1,
        /// Analog.
        Analog = 2,
    }
);

fri_enum!(
    /// `FriIODirection` of one I/O value.
    IoDirection, "direction" {
        /// Controller input.
        Input = 0,
        /// Controller output.
        Output = 1,
    }
);
