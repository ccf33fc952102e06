//! Joining a ROS 2 graph over DDS: the names every ROS 2 middleware puts on the wire (the topic
//! `/a/b` is the DDS topic `rt/a/b`), the QoS profiles, and typed readers and writers on one
//! domain participant. I/O: the participant runs rustdds's own threads (discovery, sockets);
//! this module only creates the entities and hands samples in and out.

use std::cell::RefCell;
use std::net::{IpAddr, Ipv4Addr};

use rustdds::no_key::{DataReader, DataWriter};
use rustdds::policy::{Durability, History, Reliability};
use rustdds::{
    CDRDeserializerAdapter, CDRSerializerAdapter, DomainParticipant, DomainParticipantBuilder,
    Publisher, QosPolicies, QosPolicyBuilder, RTPSEntity, Subscriber, TopicKind,
};

use jservo_flags::{DdsArgs, RosDistro};

use crate::msg::{Gid, Gid16, Gid24, Message, NodeEntitiesInfo, ParticipantEntitiesInfo};

/// How to join a graph.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Settings {
    /// The DDS domain id, 0 to [`MAX_DOMAIN_ID`].
    pub domain: u16,
    /// The distribution (the format of the graph's own topic).
    pub distro: RosDistro,
    /// The interfaces DDS uses, by name or IPv4 address (empty: all).
    pub interfaces: Vec<String>,
}

impl Settings {
    /// The settings the flags give, with `$ROS_DOMAIN_ID` and `$ROS_DISTRO` for those not
    /// given.
    pub fn of(args: &DdsArgs) -> Result<Settings, String> {
        if !args.interface.is_empty() {
            pick_interfaces(&args.interface, &local_ipv4()?)?;
        }
        Ok(Settings {
            domain: match args.domain_id {
                Some(d) => d,
                None => domain_from_env()?,
            },
            distro: args.distro()?,
            interfaces: args.interface.clone(),
        })
    }
}

impl std::fmt::Display for Settings {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        use clap::ValueEnum;
        let distro = self.distro.to_possible_value().expect("not hidden");
        write!(f, "DDS domain {} ({}", self.domain, distro.get_name())?;
        if !self.interfaces.is_empty() {
            write!(f, ", on {}", self.interfaces.join(","))?;
        }
        f.write_str(")")
    }
}

/// The addresses of the `wanted` interfaces (names or IPv4 addresses) among this host's
/// `local` ones (name, address): every IPv4 address of a named interface. An address or a name
/// that is not here is an error that lists what is.
pub fn pick_interfaces(
    wanted: &[String],
    local: &[(String, Ipv4Addr)],
) -> Result<Vec<IpAddr>, String> {
    let known = || {
        local
            .iter()
            .map(|(n, a)| format!("{n} {a}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let mut out = Vec::new();
    for w in wanted {
        let found: Vec<Ipv4Addr> = match w.parse::<Ipv4Addr>() {
            Ok(ip) => local
                .iter()
                .filter(|(_, a)| *a == ip)
                .map(|(_, a)| *a)
                .collect(),
            Err(_) => local
                .iter()
                .filter(|(n, _)| n == w)
                .map(|(_, a)| *a)
                .collect(),
        };
        if found.is_empty() {
            return Err(format!(
                "--interface {w}: no interface of this host has that name or IPv4 address \
                 (here: {})",
                known()
            ));
        }
        for a in found.into_iter().map(IpAddr::V4) {
            if !out.contains(&a) {
                out.push(a);
            }
        }
    }
    Ok(out)
}

/// This host's interfaces' IPv4 addresses, with the interfaces' names (getifaddrs).
pub fn local_ipv4() -> Result<Vec<(String, Ipv4Addr)>, String> {
    let mut head: *mut libc::ifaddrs = std::ptr::null_mut();
    // SAFETY: getifaddrs fills `head` with a list that freeifaddrs releases below; each node's
    // name is a NUL-terminated string and `ifa_addr`, when not null, points to a sockaddr of
    // the family it names.
    unsafe {
        if libc::getifaddrs(&mut head) != 0 {
            return Err(format!(
                "listing the network interfaces: {}",
                std::io::Error::last_os_error()
            ));
        }
        let mut out = Vec::new();
        let mut p = head;
        while !p.is_null() {
            let ifa = &*p;
            if !ifa.ifa_addr.is_null() && i32::from((*ifa.ifa_addr).sa_family) == libc::AF_INET {
                let sin = &*(ifa.ifa_addr as *const libc::sockaddr_in);
                let name = std::ffi::CStr::from_ptr(ifa.ifa_name).to_string_lossy();
                let addr = Ipv4Addr::from(u32::from_be(sin.sin_addr.s_addr));
                out.push((name.into_owned(), addr));
            }
            p = ifa.ifa_next;
        }
        libc::freeifaddrs(head);
        Ok(out)
    }
}

/// The node's namespace and name of the ROS namespace `ns` (`/jservo/fr3`: `/jservo` and
/// `fr3`), so that the node's `~/x` is `ns/x`.
pub fn node_of(ns: &str) -> Result<(String, String), String> {
    valid_ros_name(ns)?;
    match ns.rsplit_once('/') {
        Some((_, "")) | None => Err(format!(
            "`{ns}`: the node's name is the namespace's last part, so it needs one"
        )),
        Some(("", name)) => Ok(("/".to_owned(), name.to_owned())),
        Some((parent, name)) => Ok((parent.to_owned(), name.to_owned())),
    }
}

/// The DDS topic of the ROS graph's own bookkeeping (no `rt/`: it is not a ROS topic).
pub const DISCOVERY_TOPIC: &str = "ros_discovery_info";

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

/// One participant on a DDS domain, with a publisher and a subscriber, and the readers and
/// writers made through it (a node's, for `ros_discovery_info`).
pub struct Graph {
    participant: DomainParticipant,
    publisher: Publisher,
    subscriber: Subscriber,
    gid_bytes: usize,
    readers: RefCell<Vec<[u8; 16]>>,
    writers: RefCell<Vec<[u8; 16]>>,
    /// The writer of the participant's entry on `ros_discovery_info` (held, never read:
    /// dropping it would withdraw the entry).
    announcer: Option<Box<dyn std::any::Any + Send>>,
}

impl Graph {
    /// Joins the graph `settings` describe.
    pub fn join(settings: &Settings) -> Result<Graph, String> {
        let domain_id = settings.domain;
        if domain_id > MAX_DOMAIN_ID {
            return Err(format!(
                "domain id {domain_id}: ROS 2 uses 0 to {MAX_DOMAIN_ID}"
            ));
        }
        let mut builder = DomainParticipantBuilder::new(domain_id);
        if !settings.interfaces.is_empty() {
            builder =
                builder.with_only_networks(pick_interfaces(&settings.interfaces, &local_ipv4()?)?);
        }
        let participant = builder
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
            gid_bytes: settings.distro.gid_bytes(),
            readers: RefCell::default(),
            writers: RefCell::default(),
            announcer: None,
        })
    }

    /// Says on `ros_discovery_info` that this participant is the node `ns` (its namespace's
    /// last part is its name, see [`node_of`]) with the readers and writers made so far, as
    /// rmw does for every node: what `ros2 node list` and `ros2 node info` show. Reliable and
    /// transient-local, so a tool that starts later still reads it.
    pub fn announce(&mut self, ns: &str) -> Result<(), String> {
        let (namespace, name) = node_of(ns)?;
        let qos = QosPolicyBuilder::new()
            .reliability(Reliability::Reliable {
                max_blocking_time: rustdds::Duration::from_millis(100),
            })
            .durability(Durability::TransientLocal)
            .history(History::KeepLast { depth: 1 })
            .build();
        let topic = self
            .participant
            .create_topic(
                DISCOVERY_TOPIC.to_owned(),
                ParticipantEntitiesInfo::<Gid16>::TYPE.to_owned(),
                &qos,
                TopicKind::NoKey,
            )
            .map_err(|e| format!("topic {DISCOVERY_TOPIC}: {e:?}"))?;
        let me = self.participant.guid().to_bytes();
        let (readers, writers) = (self.readers.borrow().clone(), self.writers.borrow().clone());
        fn send<G: Gid>(
            publisher: &Publisher,
            topic: &rustdds::Topic,
            qos: QosPolicies,
            node: (String, String),
            participant: [u8; 16],
            entities: (&[[u8; 16]], &[[u8; 16]]),
        ) -> Result<Box<dyn std::any::Any + Send>, String>
        where
            ParticipantEntitiesInfo<G>: Message,
        {
            let ids = |v: &[[u8; 16]]| v.iter().map(|g| G::of(*g)).collect();
            let info = ParticipantEntitiesInfo {
                gid: G::of(participant),
                node_entities_info_seq: vec![NodeEntitiesInfo {
                    node_namespace: node.0,
                    node_name: node.1,
                    reader_gid_seq: ids(entities.0),
                    writer_gid_seq: ids(entities.1),
                }],
            };
            let w: Writer<ParticipantEntitiesInfo<G>> = publisher
                .create_datawriter_no_key_cdr(topic, Some(qos))
                .map_err(|e| format!("a writer of {DISCOVERY_TOPIC}: {e:?}"))?;
            w.write(info, None)
                .map_err(|e| format!("writing {DISCOVERY_TOPIC}: {e:?}"))?;
            Ok(Box::new(w))
        }
        let args = (namespace, name);
        let entities = (&readers[..], &writers[..]);
        self.announcer = Some(if self.gid_bytes == 24 {
            send::<Gid24>(&self.publisher, &topic, qos, args, me, entities)?
        } else {
            send::<Gid16>(&self.publisher, &topic, qos, args, me, entities)?
        });
        Ok(())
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
        let w = self
            .publisher
            .create_datawriter_no_key_cdr::<T>(&topic, Some(Profile::Default.qos()))
            .map_err(|e| format!("a writer of {name}: {e:?}"))?;
        self.writers.borrow_mut().push(w.guid().to_bytes());
        Ok(w)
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
        self.readers.borrow_mut().push(reliable.guid().to_bytes());
        Ok([reliable, self.reader(name)?])
    }

    /// A reader of `T` on the ROS topic `name` that matches any publisher's QoS.
    pub fn reader<T: Message>(&self, name: &str) -> Result<Reader<T>, String> {
        let topic = self.topic::<T>(name, Profile::AnyPublisher)?;
        let r = self
            .subscriber
            .create_datareader_no_key_cdr::<T>(&topic, Some(Profile::AnyPublisher.qos()))
            .map_err(|e| format!("a reader of {name}: {e:?}"))?;
        self.readers.borrow_mut().push(r.guid().to_bytes());
        Ok(r)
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

    #[test]
    fn a_namespace_ends_in_the_node_name() {
        assert_eq!(
            node_of("/jservo/fr3"),
            Ok(("/jservo".to_owned(), "fr3".to_owned()))
        );
        assert_eq!(node_of("/arm"), Ok(("/".to_owned(), "arm".to_owned())));
        assert!(node_of("/").unwrap_err().contains("needs one"));
        assert!(node_of("/a-b").is_err());
    }

    #[test]
    fn interfaces_are_named_or_addressed_and_must_be_here() {
        let local = vec![
            ("lo".to_owned(), Ipv4Addr::LOCALHOST),
            ("veth0".to_owned(), Ipv4Addr::new(10, 7, 0, 1)),
            ("veth0".to_owned(), Ipv4Addr::new(10, 8, 0, 1)),
        ];
        let ip = |a, b, c, d| IpAddr::V4(Ipv4Addr::new(a, b, c, d));
        assert_eq!(
            pick_interfaces(&["veth0".into()], &local),
            Ok(vec![ip(10, 7, 0, 1), ip(10, 8, 0, 1)])
        );
        assert_eq!(
            pick_interfaces(&["127.0.0.1".into(), "lo".into()], &local),
            Ok(vec![ip(127, 0, 0, 1)])
        );
        for bad in ["eth9", "10.7.0.2"] {
            let e = pick_interfaces(&[bad.into()], &local).unwrap_err();
            assert!(e.contains(bad) && e.contains("veth0 10.7.0.1"), "{e}");
        }
    }
}
