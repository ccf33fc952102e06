//! Named codes: the enums whose values cross a process boundary (on the wire as `u32`, on the
//! command line and in JSON as a name). Each is defined once with [`named_enum!`], which gives it
//! explicit discriminants, `TryFrom<u32>`, `FromStr`, `Display` and the list of all values, so
//! a code or a name is never re-derived by hand elsewhere.

use core::fmt;

/// A `u32` that names no value of the enum it was read as (a peer of another version, or
/// garbage in shared memory).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UnknownCode {
    /// What was being decoded ("estimator", "loop state", ...).
    pub what: &'static str,
    /// The code.
    pub code: u32,
}

impl fmt::Display for UnknownCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "unknown {} code {}", self.what, self.code)
    }
}

impl std::error::Error for UnknownCode {}

/// A name that names no value of the enum, with the names that would have been accepted.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnknownName {
    /// What was being parsed.
    pub what: &'static str,
    /// The name given.
    pub name: String,
    /// Every accepted name.
    pub expected: &'static [&'static str],
}

impl fmt::Display for UnknownName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "unknown {} `{}` (expected one of: {})",
            self.what,
            self.name,
            self.expected.join(", ")
        )
    }
}

impl std::error::Error for UnknownName {}

/// Defines an enum with wire codes and names:
///
/// ```
/// jservo_core::named_enum! {
///     /// What a fruit is.
///     pub enum Fruit: "fruit" {
///         /// Red.
///         Apple = 1 => "apple",
///         /// Yellow.
///         Banana = 2 => "banana",
///     }
/// }
/// assert_eq!(Fruit::try_from(2), Ok(Fruit::Banana));
/// assert_eq!("apple".parse::<Fruit>().unwrap().code(), 1);
/// assert!(Fruit::try_from(3).is_err() && "kiwi".parse::<Fruit>().is_err());
/// ```
#[macro_export]
macro_rules! named_enum {
    (
        $(#[$meta:meta])*
        $vis:vis enum $name:ident : $what:literal {
            $( $(#[$vmeta:meta])* $variant:ident = $code:literal => $text:literal, )+
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        #[repr(u32)]
        $vis enum $name {
            $( $(#[$vmeta])* $variant = $code, )+
        }

        impl $name {
            /// Every value, in declaration order.
            pub const ALL: [$name; { [$($code),+].len() }] = [$($name::$variant),+];
            /// Every name, in declaration order.
            pub const NAMES: [&'static str; { [$($code),+].len() }] = [$($text),+];

            /// The name used on the command line, in JSON and in logs.
            pub fn as_str(self) -> &'static str {
                match self {
                    $( $name::$variant => $text, )+
                }
            }

            /// The code carried on the wire.
            pub fn code(self) -> u32 {
                self as u32
            }
        }

        impl ::core::convert::TryFrom<u32> for $name {
            type Error = $crate::ids::UnknownCode;
            fn try_from(code: u32) -> Result<Self, Self::Error> {
                match code {
                    $( $code => Ok($name::$variant), )+
                    _ => Err($crate::ids::UnknownCode { what: $what, code }),
                }
            }
        }

        impl ::core::str::FromStr for $name {
            type Err = $crate::ids::UnknownName;
            fn from_str(s: &str) -> Result<Self, Self::Err> {
                match s {
                    $( $text => Ok($name::$variant), )+
                    _ => Err($crate::ids::UnknownName {
                        what: $what,
                        name: s.to_owned(),
                        expected: &$name::NAMES,
                    }),
                }
            }
        }

        impl ::core::fmt::Display for $name {
            fn fmt(&self, f: &mut ::core::fmt::Formatter<'_>) -> ::core::fmt::Result {
                f.write_str(self.as_str())
            }
        }
    };
}
