//! Joining a ROS 2 graph over DDS: the names every ROS 2 middleware puts on the wire (the topic
//! `/a/b` is the DDS topic `rt/a/b`), the QoS profiles, and typed readers and writers on one
//! domain participant. I/O: the participant runs rustdds's own threads (discovery, sockets);
//! this module only creates the entities and hands samples in and out.

use rustdds::no_key::{DataReader, DataWriter};
use rustdds::policy::{Durability, History, Reliability};
use rustdds::{
    CDRDeserializerAdapter, CDRSerializerAdapter, DomainParticipant, DomainParticipantBuilder,
    Publisher, QosPolicies, QosPolicyBuilder, Subscriber, TopicKind,
};

use crate::msg::Message;

/// The highest DDS domain id ROS 2 uses (the RTPS port mapping's limit on one host).
pub const MAX_DOMAIN_ID: u16 = 232;

/// The domain id `$ROS_DOMAIN_ID` names, else 0 (ROS's default).
pub fn domain_from_env() -> Result<u16, String> {
    match std::env::var("ROS_DOMAIN_ID") {
        Err(_) => Ok(0),
        Ok(v) => match v.trim().parse::<u16>() {
            Ok(d) if d <= MAX_DOMAIN_ID => Ok(d),
            _ => Err(format!(
                "ROS_DOMAIN_ID={v} is not a domain id (0 to {MAX_DOMAIN_ID})"
            )),
        },
    }
}

/// A ROS name checked: `/`-separated tokens of letters, digits and `_`, none starting with a
/// digit, no `__` and no trailing `/` (the rules of rcl's name validation).
pub fn valid_ros_name(name: &str) -> Result<(), String> {
    let Some(rest) = name.strip_prefix('/') else {
        return Err(format!("`{name}` must start with `/`"));
    };
    if rest.is_empty() {
        return Ok(());
    }
    for token in rest.split('/') {
        let first = token.chars().next();
        let ok = !token.is_empty()
            && token.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
            && !first.is_some_and(|c| c.is_ascii_digit())
            && !token.contains("__");
        if !ok {
            return Err(format!(
                "`{name}`: each part must be letters, digits and `_`, not start with a digit, \
                 and have no `__` (`{token}` does not)"
            ));
        }
    }
    Ok(())
}

/// The DDS topic of the ROS topic `name` (absolute): `rt/...`.
pub fn dds_topic(name: &str) -> String {
    format!("rt{name}")
}

/// The QoS of a topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Profile {
    /// ROS 2's default for publishers: reliable, volatile, keep the last 10.
    Default,
    /// What the bridge subscribes with: best effort, volatile, keep the last 10. A best-effort
    /// reader matches reliable and best-effort writers alike (and a volatile one
    /// transient-local ones), so no publisher's QoS is refused.
    AnyPublisher,
}

impl Profile {
    fn qos(self) -> QosPolicies {
        let reliability = match self {
            Profile::Default => Reliability::Reliable {
                max_blocking_time: rustdds::Duration::from_millis(100),
            },
            Profile::AnyPublisher => Reliability::BestEffort,
        };
        QosPolicyBuilder::new()
            .reliability(reliability)
            .durability(Durability::Volatile)
            .history(History::KeepLast { depth: 10 })
            .build()
    }
}

/// A typed writer of one topic.
pub type Writer<T> = DataWriter<T, CDRSerializerAdapter<T>>;
/// A typed reader of one topic.
pub type Reader<T> = DataReader<T, CDRDeserializerAdapter<T>>;

/// One participant on a DDS domain, with a publisher and a subscriber.
pub struct Graph {
    participant: DomainParticipant,
    publisher: Publisher,
    subscriber: Subscriber,
}

impl Graph {
    /// Joins domain `domain_id` (0 to [`MAX_DOMAIN_ID`]).
    pub fn join(domain_id: u16) -> Result<Graph, String> {
        if domain_id > MAX_DOMAIN_ID {
            return Err(format!(
                "domain id {domain_id}: ROS 2 uses 0 to {MAX_DOMAIN_ID}"
            ));
        }
        let participant = DomainParticipantBuilder::new(domain_id)
            .build()
            .map_err(|e| format!("joining DDS domain {domain_id}: {e:?}"))?;
        let qos = Profile::Default.qos();
        let publisher = participant
            .create_publisher(&qos)
            .map_err(|e| format!("a DDS publisher: {e:?}"))?;
        let subscriber = participant
            .create_subscriber(&Profile::AnyPublisher.qos())
            .map_err(|e| format!("a DDS subscriber: {e:?}"))?;
        Ok(Graph {
            participant,
            publisher,
            subscriber,
        })
    }

    fn topic<T: Message>(&self, name: &str, profile: Profile) -> Result<rustdds::Topic, String> {
        valid_ros_name(name)?;
        self.participant
            .create_topic(
                dds_topic(name),
                T::TYPE.to_owned(),
                &profile.qos(),
                TopicKind::NoKey,
            )
            .map_err(|e| format!("topic {name}: {e:?}"))
    }

    /// A writer of `T` on the ROS topic `name`, with ROS's default QoS.
    pub fn writer<T: Message>(&self, name: &str) -> Result<Writer<T>, String> {
        let topic = self.topic::<T>(name, Profile::Default)?;
        self.publisher
            .create_datawriter_no_key_cdr::<T>(&topic, Some(Profile::Default.qos()))
            .map_err(|e| format!("a writer of {name}: {e:?}"))
    }

    /// Two readers of `T` on the ROS topic `name`, for a message that must not be lost (a
    /// stop): a reliable one, which a reliable publisher's samples reach even when they were
    /// sent just as the two matched (DDS resends them until they are acknowledged), and a
    /// best-effort one for best-effort publishers. A reliable publisher reaches both: the
    /// message is then taken twice.
    pub fn sure_readers<T: Message>(&self, name: &str) -> Result<[Reader<T>; 2], String> {
        let topic = self.topic::<T>(name, Profile::Default)?;
        let reliable = self
            .subscriber
            .create_datareader_no_key_cdr::<T>(&topic, Some(Profile::Default.qos()))
            .map_err(|e| format!("a reader of {name}: {e:?}"))?;
        Ok([reliable, self.reader(name)?])
    }

    /// A reader of `T` on the ROS topic `name` that matches any publisher's QoS.
    pub fn reader<T: Message>(&self, name: &str) -> Result<Reader<T>, String> {
        let topic = self.topic::<T>(name, Profile::AnyPublisher)?;
        self.subscriber
            .create_datareader_no_key_cdr::<T>(&topic, Some(Profile::AnyPublisher.qos()))
            .map_err(|e| format!("a reader of {name}: {e:?}"))
    }
}

/// Takes every sample waiting on `reader` (at most `max`), oldest first, handing each to
/// `each`; returns how many could not be read (not decodable as `T`: a type of the same name
/// with another layout).
pub fn drain<T: Message>(reader: &mut Reader<T>, max: usize, mut each: impl FnMut(T)) -> u64 {
    let mut bad = 0;
    for _ in 0..max {
        match reader.take_next_sample() {
            Ok(Some(s)) => each(s.into_value()),
            Ok(None) => break,
            Err(_) => bad += 1,
        }
    }
    bad
}

/// [`drain`], with each sample's writer (its DDS GUID): a topic may have several publishers.
pub fn drain_from<T: Message>(
    reader: &mut Reader<T>,
    max: usize,
    mut each: impl FnMut(rustdds::GUID, T),
) -> u64 {
    let mut bad = 0;
    for _ in 0..max {
        match reader.take_next_sample() {
            Ok(Some(s)) => {
                let writer = s.sample_info().writer_guid();
                each(writer, s.into_value())
            }
            Ok(None) => break,
            Err(_) => bad += 1,
        }
    }
    bad
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ros_names_follow_rcl_rules() {
        for good in ["/", "/jservo/fr3", "/joint_states", "/a/b_c/d2"] {
            assert_eq!(valid_ros_name(good), Ok(()), "{good}");
        }
        for (bad, why) in [
            ("jservo", "start with `/`"),
            ("/jservo/fr3-kill", "`fr3-kill`"),
            ("/a//b", "``"),
            ("/2d", "`2d`"),
            ("/a__b", "`a__b`"),
            ("/a/", "``"),
        ] {
            let e = valid_ros_name(bad).unwrap_err();
            assert!(e.contains(why), "{bad}: {e}");
        }
        assert_eq!(dds_topic("/joint_states"), "rt/joint_states");
    }
}
