//! The channels of a recording: topic, what each field holds, and the JSON Schema Foxglove
//! reads it with. One table, so the writer, the schemas, the reader and the docs cannot
//! disagree (`docs/recordings.md` is checked against it by a test).

/// A field's JSON type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// A number (non-finite values are the strings `NaN`, `Infinity`, `-Infinity`).
    Number,
    /// An unsigned integer.
    Integer,
    /// An integer or null.
    OptInteger,
    /// A string.
    Text,
    /// true / false.
    Bool,
    /// An array of numbers.
    Vector,
    /// An array of arrays of numbers (rows).
    Matrix,
    /// An object (see the description).
    Object,
}

/// One channel.
#[derive(Debug, Clone, Copy)]
pub struct Channel {
    /// MCAP topic.
    pub topic: &'static str,
    /// Schema name.
    pub schema: &'static str,
    /// What a message holds and when one is written.
    pub about: &'static str,
    /// Its fields: name, type, meaning.
    pub fields: &'static [(&'static str, Kind, &'static str)],
}

/// The channels, by [`Topic`] index.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Topic {
    /// The run's configuration, once.
    Config = 0,
    /// What the loop was given each step: replay's input.
    Input = 1,
    /// Tip, target and error.
    Tip = 2,
    /// Joint positions and rates.
    Joints = 3,
    /// The estimate.
    Estimate = 4,
    /// Timing of the live loop.
    Timing = 5,
    /// Loop state and counters.
    State = 6,
    /// Operators' changes, at the step they took effect.
    Control = 7,
    /// What the loop's rules reported.
    Event = 8,
}

impl Topic {
    /// Every topic, in index order.
    pub const ALL: [Topic; 9] = [
        Topic::Config,
        Topic::Input,
        Topic::Tip,
        Topic::Joints,
        Topic::Estimate,
        Topic::Timing,
        Topic::State,
        Topic::Control,
        Topic::Event,
    ];

    /// Its description.
    pub fn channel(self) -> &'static Channel {
        &CHANNELS[self as usize]
    }

    /// The topic named `topic`.
    pub fn of(topic: &str) -> Option<Topic> {
        Topic::ALL.into_iter().find(|t| t.channel().topic == topic)
    }
}

const STEP: (&str, Kind, &str) = ("step", Kind::Integer, "step index, from 0");
const T: (&str, Kind, &str) = ("t", Kind::Number, "seconds since the loop started");

/// The channels, in [`Topic`] order.
pub const CHANNELS: [Channel; 9] = [
    Channel {
        topic: "/jservo/config",
        schema: "jservo.Config",
        about: "once, first: who wrote the file and how the loop was set up",
        fields: &[
            ("source", Kind::Text, "`jservod` or `sim`"),
            (
                "argv",
                Kind::Object,
                "the flags that rebuild the loop (array of strings)",
            ),
            ("robot", Kind::Text, "robot name"),
            (
                "joints",
                Kind::Object,
                "joint names, in order (array of strings)",
            ),
            ("rate_hz", Kind::Number, "control rate"),
            ("version", Kind::Text, "jservo version that wrote it"),
            ("format", Kind::Integer, "recording format version (1)"),
        ],
    },
    Channel {
        topic: "/jservo/input",
        schema: "jservo.Input",
        about: "every step: exactly what the control loop was given (replay feeds it back)",
        fields: &[
            STEP,
            ("epoch", Kind::Integer, "the daemon's command epoch"),
            ("started_ns", Kind::Integer, "when the loop started, ns"),
            ("deadline_ns", Kind::Integer, "the step's deadline, ns"),
            ("wake_ns", Kind::Integer, "when the step ran, ns"),
            ("done_ns", Kind::Integer, "when its work was done, ns"),
            (
                "reading",
                Kind::Object,
                "the plant's reading (null: none): epoch, seq, cmd_epoch, cmd_seq, time_ns, q, \
                 executed, tip, tip_time_ns, tip_seq, watchdog, leaving, joints, \
                 link_success_rate (NaN: no hardware link), link_lost, robot_faults, \
                 robot_fault (the newest one's name)",
            ),
        ],
    },
    Channel {
        topic: "/jservo/tip",
        schema: "jservo.Tip",
        about: "every step: where the loop believes the tip is and where it should be",
        fields: &[
            STEP,
            T,
            (
                "tip",
                Kind::Vector,
                "the tip now: last frame carried forward with Ĵ, m",
            ),
            ("target", Kind::Vector, "the target, m"),
            ("error", Kind::Vector, "target − tip, m"),
            ("error_m", Kind::Number, "‖target − tip‖, m"),
            ("true_tip", Kind::Vector, "simulator only: the true tip, m"),
            (
                "true_error",
                Kind::Vector,
                "simulator only: target − true tip, m",
            ),
        ],
    },
    Channel {
        topic: "/jservo/joints",
        schema: "jservo.Joints",
        about: "every step: joints measured and commanded",
        fields: &[
            STEP,
            T,
            (
                "q",
                Kind::Vector,
                "joint positions from the encoders, m or rad",
            ),
            (
                "qdot",
                Kind::Vector,
                "rates the plant reports executing, m/s or rad/s",
            ),
            (
                "omega",
                Kind::Vector,
                "rates commanded this step (zero when holding)",
            ),
            ("mode", Kind::Text, "`run` or `hold`"),
            (
                "rate_scale",
                Kind::Number,
                "factor the rates were scaled by for speed limits",
            ),
            (
                "joints_at_limit",
                Kind::Integer,
                "joints out of the inverse at a position limit",
            ),
            (
                "singularity",
                Kind::Text,
                "`clear`, `slowing` or `halted`: what the singularity guard did",
            ),
            (
                "sigma_min",
                Kind::Number,
                "σ_min the singularity guard watched, weighted by the joints' speeds",
            ),
        ],
    },
    Channel {
        topic: "/jservo/estimate",
        schema: "jservo.Estimate",
        about: "every step: the Jacobian estimate and the filter's diagnostics",
        fields: &[
            STEP,
            T,
            ("estimator", Kind::Text, "estimator in use"),
            ("j_hat", Kind::Matrix, "Ĵ, 3 rows of n"),
            ("j_true", Kind::Matrix, "simulator only: the true Jacobian"),
            (
                "innovation",
                Kind::Vector,
                "latest innovation (m; m/s for the velocity form)",
            ),
            ("trace_p", Kind::Number, "trace of P"),
            ("lambda", Kind::Number, "fading factor λ"),
            (
                "nis_mean",
                Kind::Number,
                "running mean of the normalised innovation squared",
            ),
            (
                "sigma_m",
                Kind::Number,
                "sensor noise the filter works with, m",
            ),
            (
                "health",
                Kind::Text,
                "`ok`, `innovations-high` or `singular`",
            ),
            (
                "frames_used",
                Kind::Integer,
                "frames the estimator used so far",
            ),
        ],
    },
    Channel {
        topic: "/jservo/timing",
        schema: "jservo.Timing",
        about: "every step of a live loop: its timing, ns",
        fields: &[
            STEP,
            T,
            ("wake_ns", Kind::Integer, "wake-up latency"),
            ("compute_ns", Kind::Integer, "wake → command written"),
            (
                "round_trip_ns",
                Kind::OptInteger,
                "command → the reading answering it",
            ),
            (
                "period_ns",
                Kind::OptInteger,
                "time since the previous wake-up",
            ),
        ],
    },
    Channel {
        topic: "/jservo/state",
        schema: "jservo.State",
        about: "every step: the loop's state, goal and counters",
        fields: &[
            STEP,
            T,
            ("state", Kind::Text, "loop state"),
            ("goal", Kind::Text, "kind of goal"),
            ("goal_step", Kind::Integer, "step the goal was set at"),
            ("goal_age_s", Kind::Number, "seconds since the goal was set"),
            ("exciting", Kind::Bool, "the start-up excitation runs"),
            (
                "stopped_step",
                Kind::OptInteger,
                "step an e-stop latched at",
            ),
            ("feedforward", Kind::Bool, "feed-forward on"),
            ("kp", Kind::Vector, "proportional gains, 1/s"),
            (
                "plant_watchdog",
                Kind::Bool,
                "the plant's watchdog stopped the robot",
            ),
            (
                "counters",
                Kind::Object,
                "steps, overruns, misses, rejected, updates, resets, losses",
            ),
        ],
    },
    Channel {
        topic: "/jservo/control",
        schema: "jservo.Control",
        about: "each operator's change, at the step it took effect",
        fields: &[
            STEP,
            ("id", Kind::Integer, "request id"),
            (
                "change",
                Kind::Object,
                "`op` and its arguments (see docs/recordings.md)",
            ),
        ],
    },
    Channel {
        topic: "/jservo/event",
        schema: "jservo.Event",
        about: "what the loop's rules reported (plant lost, rejected readings, health, ...)",
        fields: &[
            STEP,
            ("kind", Kind::Text, "event kind"),
            ("detail", Kind::Text, "the event in full"),
        ],
    },
];

fn kind_schema(k: Kind) -> &'static str {
    const NUM: &str = r#"{"type":["number","string"]}"#;
    match k {
        Kind::Number => NUM,
        Kind::Integer => r#"{"type":"integer"}"#,
        Kind::OptInteger => r#"{"type":["integer","null"]}"#,
        Kind::Text => r#"{"type":"string"}"#,
        Kind::Bool => r#"{"type":"boolean"}"#,
        Kind::Vector => r#"{"type":"array","items":{"type":["number","string"]}}"#,
        Kind::Matrix => {
            r#"{"type":"array","items":{"type":"array","items":{"type":["number","string"]}}}"#
        }
        Kind::Object => r#"{}"#,
    }
}

/// The channel's JSON Schema.
pub fn json_schema(c: &Channel) -> String {
    let props: Vec<String> = c
        .fields
        .iter()
        .map(|(name, kind, about)| {
            let mut s = kind_schema(*kind).to_owned();
            s.pop();
            let sep = if s.len() > 1 { "," } else { "" };
            format!(
                "\"{name}\":{s}{sep}\"description\":{}}}",
                serde_json::Value::from(*about)
            )
        })
        .collect();
    format!(
        "{{\"title\":\"{}\",\"description\":{},\"type\":\"object\",\"properties\":{{{}}}}}",
        c.schema,
        serde_json::Value::from(c.about),
        props.join(",")
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn doc(name: &str) -> String {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../docs")
            .join(name);
        std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
    }

    #[test]
    fn the_docs_name_every_channel_and_field() {
        let text = doc("recordings.md");
        for t in Topic::ALL {
            let c = t.channel();
            let row = text
                .lines()
                .find(|l| l.starts_with(&format!("| `{}` |", c.topic)))
                .unwrap_or_else(|| panic!("docs/recordings.md has no row for {}", c.topic));
            for (name, _, _) in c.fields {
                assert!(
                    row.contains(&format!("`{name}`")),
                    "{}: `{name}` not in {row}",
                    c.topic
                );
            }
        }
    }

    #[test]
    fn the_foxglove_layout_plots_fields_that_exist() {
        let layout: serde_json::Value = serde_json::from_str(&doc("foxglove-layout.json")).unwrap();
        let mut seen = 0;
        for panel in layout["configById"].as_object().unwrap().values() {
            let paths = panel["paths"].as_array().cloned().unwrap_or_default();
            let mut refs: Vec<String> = paths
                .iter()
                .map(|p| p["value"].as_str().unwrap().to_owned())
                .collect();
            if let Some(t) = panel["topicPath"].as_str() {
                refs.push(t.to_owned());
            }
            for r in refs {
                let (topic, field) = r.split_once('.').unwrap_or((r.as_str(), ""));
                let t = Topic::of(topic).unwrap_or_else(|| panic!("no channel {topic}"));
                let field = field.split('[').next().unwrap();
                assert!(
                    field.is_empty() || t.channel().fields.iter().any(|(n, _, _)| *n == field),
                    "{r}: no field `{field}`"
                );
                seen += 1;
            }
        }
        assert!(seen >= 6);
    }

    #[test]
    fn schemas_are_json_and_topics_index_in_order() {
        for (i, t) in Topic::ALL.into_iter().enumerate() {
            assert_eq!(t as usize, i);
            assert_eq!(Topic::of(t.channel().topic), Some(t));
            let s: serde_json::Value = serde_json::from_str(&json_schema(t.channel())).unwrap();
            let props = s["properties"].as_object().unwrap();
            assert_eq!(props.len(), t.channel().fields.len());
            for (name, _, about) in t.channel().fields {
                assert_eq!(props[*name]["description"], *about);
            }
        }
    }
}
